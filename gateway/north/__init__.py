"""Northbound views of the site's cranes: the OPC UA server and MQTT Sparkplug B.

Each is a view of the same records REST serves (``GatewayService.snapshot``) and sends
commands the way REST does (``gateway.north.commands``): no adapter reaches into a cycle.
"""

"""The event list's sentences, in the words an operator uses, all written here.

"IDLE -> ACCELERATING" is the state machine talking; the person at the dashboard wants
"trolley accelerating forward", and "trolley stopped: PLC link lost" rather than
"IDLE -> FAULT". Every event text the gateway derives from the cycle's status
(``gateway.state_events``) is worded by a function of this module, so the wording is
changed in one place. Programs do not parse these sentences: each event carries its
machine-readable fields beside the text (``Event.data``: the state and the one before,
the direction, the fault or refusal code), the same fields its JSON log record has.

An axis is named by its name in the profile ("bridge"); a one-axis crane's only axis is
the trolley.
"""

from __future__ import annotations

from gateway.codes import FaultCode, GatewayState
from gateway.plc.signal_names import TROLLEY, AxisName

MOVING = (GatewayState.ACCELERATING, GatewayState.CRUISING, GatewayState.DECELERATING)


def axis_word(axis: AxisName | None) -> str:
    return TROLLEY if axis is None else axis


def _way(direction: int) -> str:
    if direction > 0:
        return " forward"
    return " in reverse" if direction < 0 else ""


def state_change(
    axis: AxisName | None,
    before: GatewayState | None,
    now: GatewayState,
    direction: int,
    fault_text: str,
) -> str:
    """One axis's change of state, ``before`` None at the gateway's start."""
    who = axis_word(axis)
    if now is GatewayState.ACCELERATING:
        return f"{who} accelerating{_way(direction)}"
    if now is GatewayState.CRUISING:
        return f"{who} moving{_way(direction)} at cruise speed"
    if now is GatewayState.DECELERATING:
        return f"{who} slowing down to rest"
    if now is GatewayState.STOPPING:
        return f"{who} stopping"
    if now is GatewayState.SETTLING:
        return f"{who} damping the swing at rest (settle)"
    if now is GatewayState.FAULT:
        return f"{who} stopped: {fault_text}" if fault_text else f"{who} stopped by a fault"
    if now is GatewayState.DISABLED:
        return f"{who} not ready: remote enable off or e-stop open"
    if before is GatewayState.FAULT:
        return f"{who} ready again, at rest"
    if before in MOVING or before in (GatewayState.STOPPING, GatewayState.SETTLING):
        return f"{who} at rest"
    return f"{who} ready, at rest"


def link_up(transport: str, fault: FaultCode) -> str:
    """The PLC link (re)connected; a latched link fault outlives it until a reset."""
    text = f"PLC link connected ({transport})"
    if fault is FaultCode.LINK_LOST:
        text += "; the fault 'PLC link lost' stays until a reset"
    return text


def link_down(last_error: str) -> str:
    return f"PLC link lost: {last_error}" if last_error else "PLC link lost"


def fault_latched(code: FaultCode, text: str) -> str:
    return f"fault {code.value}: {text}"


def fault_reset(code: FaultCode, text: str) -> str:
    return f"fault {code.value} reset ({text})"


def cause_appeared(code: FaultCode, text: str, axes: tuple[AxisName, ...]) -> str:
    where = f" ({', '.join(axes)})" if axes else ""
    return f"present now: {text}{where} (code {code.value})"


def cause_cleared(code: FaultCode, text: str, axes: tuple[AxisName, ...]) -> str:
    where = f" ({', '.join(axes)})" if axes else ""
    return f"no longer present: {text}{where} (code {code.value})"


def reset_blocked(fault: FaultCode, fault_text: str, present: str) -> str:
    """A reset (the PLC's, or one the API did not answer for) that could not clear."""
    return f"reset did not clear fault {fault.value} ({fault_text}): still present: {present}"


def refusal_began(axis: AxisName | None, code: FaultCode, text: str) -> str:
    where = f"{axis}: " if axis is not None else ""
    return f"{where}refusal {code.value}: {text}"


def refusal_over(axis: AxisName | None, code: FaultCode, text: str) -> str:
    where = f"{axis}: " if axis is not None else ""
    return f"{where}refusal {code.value} over ({text})"


def payload_changed(payload_id: int, name: str, before: int | None) -> str:
    return f"payload {payload_id} '{name}' (was {before})"

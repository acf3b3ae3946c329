"""Is a host loopback? Its addresses are, every one, as this machine resolves it now.

A name is not an address: ``localhost`` is loopback only if the resolver says so
(``/etc/hosts`` can point it anywhere, and a resolver that answers from DNS may), and a
name the resolver turns into several addresses reaches any of them. So a name counts as
loopback only when it resolves and every address it resolves to is loopback; a name that
does not resolve is not. The rules that lean on it (policy None for an OPC UA endpoint,
an API listener without a token) would otherwise let traffic in the clear leave the host.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Iterable


def all_loopback(addresses: Iterable[str]) -> bool:
    """At least one address, and every one of them loopback."""
    found = [ipaddress.ip_address(address.split("%")[0]) for address in addresses]
    return bool(found) and all(address.is_loopback for address in found)


def is_loopback(host: str) -> bool:
    """``host`` (an address, or a name resolved here and now) reaches this machine only."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError):
        return False  # does not resolve: nothing says where it leads
    return all_loopback(str(info[4][0]) for info in infos)

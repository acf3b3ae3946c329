"""A host is loopback only if every address it resolves to is (``gateway.loopback``).

Resolved by this machine's own resolver: ``localhost`` (its hosts file: 127.0.0.1), a
name it cannot resolve, and ``10.1``, which ``getaddrinfo`` turns into 10.0.0.1 (the short
IPv4 form): a name that reaches off this host, found with no network at all. A name that
resolves to loopback and to another address at once is what no resolver here answers, so
the rule's "every" is tested on the addresses themselves.
"""

from __future__ import annotations

import socket

import pytest

from gateway.loopback import all_loopback, is_loopback
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.test_opcua_security_rules import opcua_map, refusal

OFF_HOST = "10.1"


def test_the_resolver_here_says_what_the_tests_lean_on() -> None:
    assert {info[4][0] for info in socket.getaddrinfo(OFF_HOST, None)} == {"10.0.0.1"}
    with pytest.raises(OSError):
        socket.getaddrinfo("plc.plant.invalid", None)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.0.0.2", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),  # as resolved here
        ("10.0.0.5", False),
        (OFF_HOST, False),  # a name that resolves off the host
        ("plc.plant.invalid", False),  # a name that does not resolve
        ("", False),
    ],
)
def test_a_host_is_loopback_only_as_resolved(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_every_address_must_be_loopback() -> None:
    assert all_loopback(["127.0.0.1", "::1"])
    assert not all_loopback(["127.0.0.1", "10.0.0.5"])
    assert not all_loopback([])
    assert all_loopback(["fe80::1%lo"]) is False  # link-local, scoped: not loopback


def test_policy_none_needs_an_endpoint_that_resolves_to_loopback(
    pytestconfig: pytest.Config,
) -> None:
    assert opcua_map(endpoint="opc.tcp://localhost:4840/crane").security.policy == "None"
    message = refusal(endpoint=f"opc.tcp://{OFF_HOST}:4840/crane")
    assert f"security.policy None is refused for endpoint host {OFF_HOST}" in message
    assert "security.policy None is refused" in refusal(endpoint="opc.tcp://plc.invalid:4840")
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="7: policy None on a name that resolves off loopback",
            transport="virtual",
            expected="refused unless every address is loopback",
            observed="refused (10.1 -> 10.0.0.1); localhost -> 127.0.0.1 allowed",
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )

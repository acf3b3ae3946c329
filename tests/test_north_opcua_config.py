"""The northbound OPC UA server's settings and its session gate, without a server.

Settings: off, loopback, SignAndEncrypt by default; every refusal names its field.
The gate (``NorthUserManager``): the real token store on a token file, the real trust
list read from a folder of certificates: what ActivateSession admits and as whom.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
from asyncua.crypto.permission_rules import UserRole
from pydantic import ValidationError

from gateway.north.opcua_access import NorthUser, NorthUserManager
from gateway.north.opcua_config import OpcUaNorthConfig
from gateway.north.opcua_north import SERVER_APPLICATION_URI, application_uri
from gateway.north.opcua_trust import TrustList
from gateway.tokens import Identity, Role, TokenStore, add_token
from sim_plant.opcua_security import generate_certificates

SECURE = {
    "enabled": True,
    "certificate": "/site/pki/server.der",
    "private_key": "/site/pki/server.pem",
    "trusted_clients": "/site/pki/trusted",
    "token_file": "/site/tokens.json",
}


def refusal(table: dict[str, Any]) -> str:
    with pytest.raises(ValidationError) as caught:
        OpcUaNorthConfig.model_validate(table)
    return str(caught.value)


def test_the_defaults_are_off_loopback_and_secured() -> None:
    config = OpcUaNorthConfig()
    assert config.enabled is False
    assert config.host == "127.0.0.1"
    assert config.port == 4841
    assert config.security_policies == ["Basic256Sha256_SignAndEncrypt"]
    assert config.allow_anonymous is False
    assert config.reset_enabled is False


def test_a_secured_server_needs_its_files_named() -> None:
    message = refusal({"enabled": True})
    assert "certificate, private_key, trusted_clients, token_file: required when enabled" in (
        message
    )
    assert OpcUaNorthConfig.model_validate(SECURE).enabled
    # policy None alone needs no certificate; anonymous only needs no token file
    lab = {"enabled": True, "security_policies": ["None"], "allow_anonymous": True}
    assert OpcUaNorthConfig.model_validate(lab).security_policies == ["None"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"port": 70000}, "port"),
        ({"security_policies": ["Basic128Rsa15"]}, "security_policies.0"),
        ({"security_policies": []}, "security_policies"),
        ({"update_hz": 0}, "update_hz"),
        ({"users": {"not a name": "operator"}}, "users.not a name.[key]"),
        ({"users": {"ann": "admin"}}, "users.ann"),
        ({"cranes": {"bay-1": {"reset": True}}}, "cranes.bay-1.reset"),
        ({"cranes": {"-bad": {}}}, "cranes.-bad.[key]"),
        ({"bind": "0.0.0.0"}, "bind"),
    ],
)
def test_a_wrong_value_names_its_field(change: dict[str, Any], field: str) -> None:
    assert f"\n{field}\n" in refusal(SECURE | change)


def test_per_crane_reset_and_roles() -> None:
    config = OpcUaNorthConfig.model_validate(
        SECURE
        | {
            "reset_enabled": False,
            "cranes": {
                "bay-1": {"reset_enabled": True, "users": {"olivia": "operator"}},
                "bay-2": {},
            },
        }
    )
    assert config.crane_reset_enabled("bay-1") is True
    assert config.crane_reset_enabled("bay-2") is False
    assert config.crane_reset_enabled("bay-3") is False
    assert config.role_on("bay-1", "olivia", Role.ENGINEER) is Role.OPERATOR  # narrowed
    assert config.role_on("bay-1", "olivia", Role.VIEWER) is Role.VIEWER  # never raised
    assert config.role_on("bay-1", "erin", Role.ENGINEER) is Role.VIEWER  # not listed
    assert config.role_on("bay-2", "erin", Role.ENGINEER) is Role.ENGINEER


@pytest.fixture
def gate_parts(tmp_path: Path) -> tuple[TokenStore, dict[str, str], TrustList, bytes, bytes]:
    tokens = tmp_path / "tokens.json"
    secrets = {
        "olivia": add_token(tokens, "olivia", Role.OPERATOR),
        "erin": add_token(tokens, "erin", Role.ENGINEER),
    }
    pair = generate_certificates(tmp_path / "pair")
    rogue = generate_certificates(tmp_path / "rogue")
    trusted = tmp_path / "trusted"
    trusted.mkdir()
    shutil.copy(pair.client_certificate, trusted / "client.der")
    (trusted / "README.txt").write_text("not a certificate", encoding="utf-8")
    trust = TrustList(trusted)
    [der] = trust.certificates
    assert der == pair.client_certificate.read_bytes()
    return TokenStore(path=tokens), secrets, trust, der, rogue.client_certificate.read_bytes()


def test_the_gate_admits_users_by_token_and_trusted_certificate(
    gate_parts: tuple[TokenStore, dict[str, str], TrustList, bytes, bytes],
) -> None:
    store, secrets, trust, trusted, rogue = gate_parts
    gate = NorthUserManager(store, None, trust, require_certificate=True, allow_anonymous=False)
    user = gate.get_user(None, "olivia", secrets["olivia"], trusted)
    assert isinstance(user, NorthUser) and user.role is UserRole.User  # never asyncua's Admin
    assert user.identity == Identity("olivia", Role.OPERATOR)
    refused = [
        gate.get_user(None, "olivia", secrets["olivia"], None),  # a None channel
        gate.get_user(None, "olivia", secrets["olivia"], rogue),  # not on the trust list
        gate.get_user(None, "olivia", secrets["erin"], trusted),  # another's token
        gate.get_user(None, "olivia", "guess", trusted),
        gate.get_user(None, "olivia", None, trusted),
        gate.get_user(None, None, None, trusted),  # anonymous, not allowed
    ]
    assert refused == [None] * len(refused)


def test_the_gate_narrows_roles_and_admits_anonymous_only_when_told(
    gate_parts: tuple[TokenStore, dict[str, str], TrustList, bytes, bytes],
) -> None:
    store, secrets, trust, trusted, _ = gate_parts
    gate = NorthUserManager(
        store,
        {"erin": Role.OPERATOR},
        trust,
        require_certificate=True,
        allow_anonymous=True,
    )
    erin = gate.get_user(None, "erin", secrets["erin"], trusted)
    assert isinstance(erin, NorthUser) and erin.identity == Identity("erin", Role.OPERATOR)
    assert gate.get_user(None, "olivia", secrets["olivia"], trusted) is None  # not listed
    anonymous = gate.get_user(None, None, None, trusted)
    assert isinstance(anonymous, NorthUser) and anonymous.identity is None


def test_the_trust_list_is_read_again_when_a_certificate_is_added_or_withdrawn(
    tmp_path: Path,
) -> None:
    """No restart for a new SCADA: the folder is looked at again (at most once a second,
    on the test's clock here), a bad file is left out and the rest taken."""
    now = [0.0]
    folder = tmp_path / "trusted"
    folder.mkdir()
    first = generate_certificates(tmp_path / "first").client_certificate
    second = generate_certificates(tmp_path / "second").client_certificate
    shutil.copy(first, folder / "first.der")
    trust = TrustList(folder, clock=lambda: now[0])
    assert trust.admits(first.read_bytes()) and not trust.admits(second.read_bytes())
    shutil.copy(second, folder / "second.der")
    (folder / "typo.pem").write_text("not a certificate", encoding="utf-8")
    now[0] = 0.5
    assert not trust.admits(second.read_bytes())  # within the second: not looked at yet
    now[0] = 1.5
    assert trust.admits(second.read_bytes())
    (folder / "first.der").unlink()
    now[0] = 3.0
    assert not trust.admits(first.read_bytes()) and trust.admits(second.read_bytes())


def test_a_trust_list_with_a_bad_certificate_stops_the_start(tmp_path: Path) -> None:
    folder = tmp_path / "trusted"
    folder.mkdir()
    (folder / "typo.der").write_bytes(b"not a certificate")
    with pytest.raises(ValueError):
        TrustList(folder)


def test_the_server_announces_its_certificate_s_application_uri(tmp_path: Path) -> None:
    """Ten hosts, ten certificates, ten ApplicationUris: an aggregator tells them apart,
    and a client's check that the URI matches the certificate holds on every host."""
    pair = generate_certificates(tmp_path / "hall-3", server_uri="urn:plant:hall-3:gateway")
    assert application_uri(pair.server_certificate) == "urn:plant:hall-3:gateway"
    assert application_uri(None) == SERVER_APPLICATION_URI

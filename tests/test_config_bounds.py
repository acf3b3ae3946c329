"""Every configuration number is finite, strictly typed and bounded; cross-field checks name
their fields; a change the running gateway can only take after a restart says so.

REST cases go through the real app and a real (not started) gateway service on a copy of
the lab-rig profile: body and profile validation and the file handling are the same as on
a running gateway, and nothing needs a soft-PLC. tests/test_api_config.py covers the
running cycle itself.
"""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import annotated_types
import httpx
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from gateway.control.scaling import drive_command
from gateway.payloads import PayloadRecipe
from gateway.physics.params import CraneParams
from gateway.physics.provenance import ResidualCheck
from gateway.plc.maps import ModbusMap, NodeEntry, RegisterBlock, RegisterEntry
from gateway.plc.register_codec import encode_block
from gateway.plc.signal_names import signals_of_outputs
from gateway.profiles import ControlConfig, InverterConfig, Profile, ProfileError, parse_profile
from gateway.service import GatewayService
from sim_plant.config import DriveConfig, EncoderConfig, PlcLogicConfig, SimConfig
from tests.api_support import AUTH, TOKEN, running_app
from tests.image_support import outputs
from tests.sim_support import LAB_RIG_MODBUS

REPO = Path(__file__).resolve().parents[1]
SINAMICS = REPO / "plc_profiles" / "sinamics-stw1-template.toml"
NOT_A_NUMBER = [math.nan, math.inf, -math.inf, True, "1"]


@dataclass(frozen=True)
class Bounded:
    name: str
    low: float
    low_open: bool
    high: float
    whole: bool

    def outside(self) -> list[float | int]:
        """The nearest values just outside the range on both sides."""
        if self.whole:
            return [int(self.low) - 1, int(self.high) + 1]
        below = self.low if self.low_open else math.nextafter(self.low, -math.inf)
        return [below, math.nextafter(self.high, math.inf)]

    def bad_values(self) -> list[Any]:
        wrong_kind = [1.5] if self.whole else []
        return [*NOT_A_NUMBER, *wrong_kind, *self.outside()]


def _kinds(model: type[BaseModel]) -> dict[str, set[str]]:
    """JSON kinds each field takes ("number", "integer", "null", ...)."""
    properties = model.model_json_schema()["properties"]
    return {
        name: {schema.get("type"), *(a.get("type") for a in schema.get("anyOf", []))}
        for name, schema in properties.items()
    }


def numeric_fields(model: type[BaseModel]) -> set[str]:
    return {name for name, kinds in _kinds(model).items() if kinds & {"number", "integer"}}


def bounded_fields(model: type[BaseModel]) -> list[Bounded]:
    """Every numeric field of ``model`` with both a lower and an upper bound."""
    found = []
    kinds = _kinds(model)
    for name, info in model.model_fields.items():
        limits = {type(m): m for m in info.metadata}
        upper = limits.get(annotated_types.Le)
        lower = limits.get(annotated_types.Ge) or limits.get(annotated_types.Gt)
        if upper is not None and lower is not None:
            low = lower.ge if isinstance(lower, annotated_types.Ge) else lower.gt
            low_open = isinstance(lower, annotated_types.Gt)
            whole = "integer" in kinds[name]
            found.append(Bounded(name, low, low_open, upper.le, whole))
    return found


SECTIONS = {"crane": CraneParams, "inverter": InverterConfig, "control": ControlConfig}
REST_FIELDS = [(section, f) for section, model in SECTIONS.items() for f in bounded_fields(model)]


def test_every_number_of_the_rest_sections_is_bounded() -> None:
    for section, model in SECTIONS.items():
        assert {f.name for f in bounded_fields(model)} == numeric_fields(model), section


@dataclass
class Gateway:
    service: GatewayService
    client: httpx.AsyncClient
    profile: Path

    async def put(self, section: str, body: dict[str, Any]) -> httpx.Response:
        """PUT with the JSON a lax client writes: NaN and Infinity as bare literals."""
        headers = {**AUTH, "content-type": "application/json"}
        return await self.client.put(
            f"/api/v1/config/{section}", content=json.dumps(body), headers=headers
        )

    async def section(self, name: str) -> dict[str, Any]:
        return (await self.client.get("/api/v1/config")).json()[name]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Gateway]:
    profile = tmp_path / "lab-rig-modbus.toml"
    shutil.copy(LAB_RIG_MODBUS, profile)
    service = GatewayService(profile)
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        yield Gateway(service, client, profile)


@pytest.mark.parametrize(
    ("section", "field"), REST_FIELDS, ids=[f"{s}.{f.name}" for s, f in REST_FIELDS]
)
async def test_a_bad_number_is_422_naming_the_field_and_nothing_changes(
    gw: Gateway, section: str, field: Bounded
) -> None:
    before = gw.profile.read_bytes()
    running = gw.service.running
    body = await gw.section(section)
    for value in field.bad_values():
        response = await gw.put(section, {**body, field.name: value})
        assert response.status_code == 422, (value, response.text)
        locations = [error["loc"] for error in response.json()["detail"]]
        assert ["body", field.name] in locations, (value, locations)
    assert gw.profile.read_bytes() == before
    assert gw.service.running == running


@pytest.mark.parametrize(
    ("section", "changes", "named"),
    [
        ("control", {"cycle_s": 0.01}, ["request_timeout_s", "cycle_s"]),
        (
            "control",
            {
                "cycle_s": 0.1,
                "plc_heartbeat_timeout_s": 0.08,
                "link_loss_s": 0.2,
                "plc_watchdog_s": 0.5,
            },
            ["plc_heartbeat_timeout_s", "cycle_s"],
        ),
        ("control", {"cycle_s": 0.06, "request_timeout_s": 0.05}, ["link_loss_s", "cycle_s"]),
        ("control", {"link_loss_s": 0.2}, ["link_loss_s", "plc_watchdog_s"]),
        ("control", {"plc_watchdog_s": 0.05}, ["link_loss_s", "plc_watchdog_s"]),
        ("control", {"reconnect_min_s": 6.0}, ["reconnect_max_s", "reconnect_min_s"]),
        ("inverter", {"hz_per_mps": 400.0}, ["hz_per_mps", "max_frequency_hz"]),
        ("inverter", {"max_frequency_hz": 25.0}, ["hz_per_mps", "max_frequency_hz"]),
        ("inverter", {"direction": "signed"}, ["max_frequency_hz"]),  # uint16 setpoint
        ("crane", {"v_max": 0.4}, ["v_max"]),  # 67 Hz for a 50 Hz drive
    ],
)
async def test_a_cross_field_problem_is_422_naming_its_fields(
    gw: Gateway, section: str, changes: dict[str, Any], named: list[str]
) -> None:
    before = gw.profile.read_bytes()
    response = await gw.put(section, {**await gw.section(section), **changes})
    assert response.status_code == 422, response.text
    assert [error["loc"] for error in response.json()["detail"]] == [["body", n] for n in named]
    assert gw.profile.read_bytes() == before


async def test_the_answer_says_which_fields_apply_live_and_which_after_a_restart(
    gw: Gateway,
) -> None:
    control = await gw.section("control")
    changes = {"cycle_s": 0.01, "request_timeout_s": 0.008, "plc_heartbeat_timeout_s": 0.3}
    response = await gw.put("control", {**control, **changes})
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["applies"] == {
        "control.cycle_s": "after restart",
        "control.request_timeout_s": "after restart",
        "control.plc_heartbeat_timeout_s": "live",
    }
    assert answer["restart_required"] is True
    assert answer["restart_fields"] == ["control.cycle_s", "control.request_timeout_s"]
    assert answer["profile"]["control"]["cycle_s"] == 0.01  # saved as asked
    # The supervisor runs the live field and the timing it started with, as answered.
    running = gw.service.running.control
    assert (running.cycle_s, running.request_timeout_s) == (0.02, 0.015)
    assert running.plc_heartbeat_timeout_s == 0.3
    assert gw.service.snapshot().cycle.cycle_s == 0.02
    # Setting the timing back to what runs clears the pending restart.
    response = await gw.put("control", {**control, "plc_heartbeat_timeout_s": 0.3})
    assert response.json()["restart_fields"] == [] and not gw.service.restart_required
    inverter = await gw.section("inverter")
    response = await gw.put("inverter", {**inverter, "hz_per_mps": 200.0})
    assert response.json()["applies"] == {"inverter.hz_per_mps": "live"}
    assert gw.service.running.inverter.hz_per_mps == 200.0


async def test_a_live_value_that_contradicts_the_timing_still_running_is_409(
    gw: Gateway,
) -> None:
    """The saved profile would be valid, but until a restart the link-loss time that runs is
    the old 0.1 s, which a 0.08 s PLC watchdog would undercut."""
    before = gw.profile.read_bytes()
    control = await gw.section("control")
    response = await gw.put("control", {**control, "link_loss_s": 0.05, "plc_watchdog_s": 0.08})
    assert response.status_code == 409, response.text
    detail = response.json()["detail"]
    assert detail.startswith("control.link_loss_s: ") and "control.link_loss_s = 0.1" in detail
    assert "restart first" in detail
    assert gw.profile.read_bytes() == before


# -- models that REST does not change: the same rules, checked on the models -------------

OTHER_MODELS: tuple[type[BaseModel], ...] = (
    PayloadRecipe,
    ResidualCheck,
    ModbusMap,
    RegisterBlock,
    RegisterEntry,
    NodeEntry,
    SimConfig,
    DriveConfig,
    EncoderConfig,
    PlcLogicConfig,
)
MODEL_CASES = [(model, field) for model in OTHER_MODELS for field in bounded_fields(model)]
LAB_MAP = tomllib.loads(LAB_RIG_MODBUS.read_text(encoding="utf-8"))["plc"]["modbus"]
VALID: dict[type[BaseModel], dict[str, Any]] = {
    PayloadRecipe: {"id": 1, "name": "short beam", "l_p": 0.3, "l_2": 0.7, "m2": 3.0},
    ModbusMap: LAB_MAP,
    RegisterEntry: {"signal": "heartbeat", "address": 3},
    RegisterBlock: {"start": 0, "count": 8, "entries": []},
    NodeEntry: {"signal": "heartbeat", "node": "Gateway.Heartbeat"},
    ResidualCheck: {
        "points": 10,
        "worst_residual_deg": 1e-4,
        "worst_ratio": 1e-4,
        "worst_at_m": 1.0,
        "target_ratio": 3e-4,
    },
}


def test_every_number_of_the_other_models_is_bounded() -> None:
    """A register constant has no range of its own: it must fit its entry's type. A register
    address is a bounded number or a "40001"-style reference string, bounded in each form."""
    unbounded = {
        (model.__name__, name)
        for model in OTHER_MODELS
        for name in numeric_fields(model) - {f.name for f in bounded_fields(model)}
    }
    assert unbounded == {("RegisterEntry", "constant"), ("RegisterEntry", "address")}


@pytest.mark.parametrize(
    ("model", "field"), MODEL_CASES, ids=[f"{m.__name__}.{f.name}" for m, f in MODEL_CASES]
)
def test_every_bounded_number_of_the_other_models_refuses_bad_values_by_name(
    model: type[BaseModel], field: Bounded
) -> None:
    valid = VALID.get(model, {})
    model.model_validate(valid)
    for value in field.bad_values():
        with pytest.raises(ValidationError) as error:
            model.model_validate({**valid, field.name: value})
        assert (field.name,) in [e["loc"] for e in error.value.errors()], value


def test_payload_recipe_and_table_numbers_are_bounded_too() -> None:
    profile = tomllib.loads(LAB_RIG_MODBUS.read_text(encoding="utf-8"))
    for path, value in [
        (("payloads", 0, "m2"), math.inf),
        (("payloads", 0, "l_2"), True),
        (("payloads", 0, "v_max"), 6.0),
        (("erl", "t_alpha", 3), math.nan),
        (("erl", "l1", 0), 0.0),
        (("erl", "provenance", "crane", "g"), 9.6),
    ]:
        data = json.loads(json.dumps(profile))
        node = data
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value
        with pytest.raises(ProfileError) as error:
            parse_profile(data)
        assert path in [tuple(e["loc"]) for e in error.value.errors], (path, error.value)


def test_a_toml_integer_is_taken_for_a_float() -> None:
    crane = CraneParams.model_validate(
        {
            "l_p": 6,
            "l_2": 4.5,
            "m1": 50,
            "m2": 2000,
            "l1_min": 2,
            "l1_max": 8,
            "v_max": 1,
            "a_max": 0.3,
        }
    )
    assert crane.m1 == 50.0 and isinstance(crane.m1, float)


def test_a_register_constant_must_fit_its_type() -> None:
    for fields in (
        {"type": "bit", "bit": 1, "constant": 2},
        {"type": "uint16", "constant": -1},
        {"type": "int16", "constant": 40_000},
        {"type": "bits", "bit": 12, "bits": 4, "constant": 16},
    ):
        with pytest.raises(ValidationError, match=r"constant|0 or 1"):
            RegisterEntry.model_validate({"address": 100, **fields})


# -- setpoints against the drive and the registers ------------------------------------------


def _lab(**sections: dict[str, Any]) -> dict[str, Any]:
    data = tomllib.loads(LAB_RIG_MODBUS.read_text(encoding="utf-8"))
    for name, changes in sections.items():
        data[name] = {**data[name], **changes}
    return data


def _refused_at(data: dict[str, Any]) -> list[tuple[str | int, ...]]:
    with pytest.raises(ProfileError) as error:
        parse_profile(data)
    return [tuple(e["loc"]) for e in error.value.errors]


def test_a_payload_whose_own_cruise_the_drive_cannot_reach_is_refused_by_name() -> None:
    data = _lab()
    data["payloads"][0]["v_max"] = 0.35  # 58 Hz with 50 Hz = 0.30 m/s
    assert _refused_at(data) == [
        ("payloads", 0, "v_max"),
        ("inverter", "hz_per_mps"),
        ("inverter", "max_frequency_hz"),
    ]


def test_a_frequency_setpoint_beyond_its_register_is_refused_by_name() -> None:
    """SINAMICS HSW: int16 at 50/16384 Hz holds at most 99.997 Hz."""
    data = tomllib.loads(SINAMICS.read_text(encoding="utf-8"))
    drive = {"rated_frequency_hz": 60.0, "drive_max_frequency_hz": 120.0}  # a 120 Hz drive
    data["inverter"] = {**data["inverter"], **drive, "max_frequency_hz": 120.0}
    assert _refused_at(data) == [
        ("inverter", "max_frequency_hz"),
        ("plc", "modbus", "outputs", "entries", 10),
    ]
    data["inverter"]["max_frequency_hz"] = 99.99
    parse_profile(data)


def test_a_planned_speed_register_that_cannot_go_negative_is_refused_by_name() -> None:
    data = _lab()
    entries = data["plc"]["modbus"]["outputs"]["entries"]
    planned = next(i for i, e in enumerate(entries) if e.get("signal") == "planned_speed_mps")
    entries[planned] = {**entries[planned], "type": "uint16"}
    assert _refused_at(data) == [
        ("crane", "v_max"),
        ("plc", "modbus", "outputs", "entries", planned),
    ]


@settings(max_examples=60, deadline=None)
@given(
    max_hz=st.floats(5, 650),
    hz_per_mps=st.floats(5, 1000),
    share=st.floats(0.01, 1.0),
    signed=st.booleans(),
    speed_share=st.floats(0, 1),
    template=st.sampled_from([LAB_RIG_MODBUS, SINAMICS]),
)
def test_a_profile_that_validates_writes_every_setpoint_of_its_range_unclamped(
    max_hz: float,
    hz_per_mps: float,
    share: float,
    signed: bool,
    speed_share: float,
    template: Path,
) -> None:
    v_max = min(share * max_hz / hz_per_mps, 5.0)
    assume(v_max >= 0.01)
    data = tomllib.loads(template.read_text(encoding="utf-8"))
    data["crane"] = {**data["crane"], "v_max": v_max}
    data.pop("payloads", None)
    direction = "signed" if signed else "reverse_bit"
    data["inverter"] = {
        "hz_per_mps": hz_per_mps,
        "max_frequency_hz": max_hz,
        "direction": direction,
        # a drive set up for the range asked: the setpoint registers are the subject here
        "rated_frequency_hz": max_hz,
        "drive_max_frequency_hz": max_hz,
        "ramp_time_s": 0.0,
    }
    try:
        profile = Profile.model_validate(data)
    except ValidationError as error:
        # Only a setpoint register that cannot hold the drive's range may refuse it.
        assert {e["loc"][0] for e in error.errors()} == {"inverter", "plc"}, error
        return
    block = profile.plc.link_map.outputs
    for sign in (1, -1):
        speed = speed_share * v_max
        command = drive_command(speed, sign, profile.inverter)
        assert abs(command.frequency_hz) == pytest.approx(speed * hz_per_mps, rel=1e-12)
        image = outputs(
            frequency_setpoint_hz=command.frequency_hz,
            reverse=command.reverse,
            planned_speed_mps=sign * speed,
        )
        encode_block(block, signals_of_outputs(image))

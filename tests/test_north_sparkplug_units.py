"""The Sparkplug B publisher's parts without a broker: config and environment, report by
exception with its deadbands, the bounded on-disk buffer, the sequence numbers."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.api.actions import Actions
from gateway.audit import AuditLog, read_audit
from gateway.demo.runner import demo_profile
from gateway.events import EventLog
from gateway.north.commands import NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.sparkplug_buffer import BufferedReport, ReportBuffer
from gateway.north.sparkplug_config import Deadbands, SparkplugConfig, with_environment
from gateway.north.sparkplug_metrics import ExceptionReport, crane_values, metric_specs
from gateway.north.sparkplug_node import SparkplugNode
from gateway.service import GatewayService
from gateway.tokens import Identity, Role

# -- config ---------------------------------------------------------------------------------


def test_off_unless_configured_and_no_unknown_fields() -> None:
    assert SparkplugConfig().enabled is False
    assert SparkplugConfig().reset_enabled is False
    with pytest.raises(ValueError, match="password"):
        SparkplugConfig.model_validate({"password": "secret"})  # never a field of the file


def test_environment_overrides_the_file_and_names_the_variable_it_refuses() -> None:
    config = SparkplugConfig.model_validate({"host": "broker.site", "port": 1883})
    env = {
        "CRANE_GATEWAY_MQTT_HOST": "10.0.0.7",
        "CRANE_GATEWAY_MQTT_PORT": "8883",
        "CRANE_GATEWAY_MQTT_CA_FILE": "/etc/ssl/site-ca.pem",
        "CRANE_GATEWAY_MQTT_USERNAME": "gateway",
        "CRANE_GATEWAY_MQTT_PASSWORD_ENV": "SITE_MQTT_PASSWORD",
    }
    merged = with_environment(config, env)
    assert (merged.host, merged.port, merged.username) == ("10.0.0.7", 8883, "gateway")
    assert merged.tls is not None and merged.tls.ca_file == Path("/etc/ssl/site-ca.pem")
    with pytest.raises(ValueError, match="SITE_MQTT_PASSWORD is not set"):
        merged.password({})
    assert merged.password({"SITE_MQTT_PASSWORD": "s3"}) == "s3"
    assert config.password({"CRANE_GATEWAY_MQTT_PASSWORD": "s4"}) == "s4"
    assert config.password({}) is None
    with pytest.raises(ValueError, match=r"port \(from CRANE_GATEWAY_MQTT_PORT\)"):
        with_environment(config, {"CRANE_GATEWAY_MQTT_PORT": "99999"})
    with pytest.raises(ValueError, match=r"cert_file and tls\.key_file go together"):
        with_environment(config, {"CRANE_GATEWAY_MQTT_CERT_FILE": "/etc/ssl/gw.pem"})
    assert with_environment(config, {}) is config


def test_password_from_a_file_read_at_each_connect(tmp_path: Path) -> None:
    secret = tmp_path / "mqtt-password"
    secret.write_text("first\n")
    config = SparkplugConfig(username="gw", password_file=secret)
    assert config.password() == "first"
    secret.write_text("rotated\n")
    assert config.password() == "rotated"
    with pytest.raises(ValueError, match="password_env or password_file"):
        SparkplugConfig.model_validate(
            {"username": "gw", "password_env": "X", "password_file": str(secret)}
        )
    with pytest.raises(ValueError, match="without a username"):
        SparkplugConfig.model_validate({"password_env": "X"})


# -- report by exception --------------------------------------------------------------------


def test_deadbands_count_from_the_value_last_reported() -> None:
    specs = metric_specs(["trolley"])
    report = ExceptionReport(specs, Deadbands(speed_mps=0.005, rope_m=0.005, swing_deg=0.01))
    speed, rope, state = "Axes/trolley/SetpointSpeed", "RopeLength", "State"
    report.born({speed: 0.0, rope: 1.0, state: "IDLE"})
    assert report.changes({speed: 0.004, rope: 1.004, state: "IDLE"}) == {}
    # a slow drift: 0.004, then 0.006 from what was reported (0.0): reported
    assert report.changes({speed: 0.006}) == {speed: 0.006}
    assert report.changes({speed: 0.009}) == {}  # 0.003 from 0.006
    assert report.changes({speed: 1e-9}) == {speed: 1e-9}  # back at rest: reported at once
    assert report.changes({speed: 0.0}) == {}
    assert report.changes({state: "ACCELERATING"}) == {state: "ACCELERATING"}
    assert report.changes({rope: None}) == {rope: None}  # a reading lost: reported
    assert report.changes({rope: 1.001}) == {rope: 1.001}
    assert report.changes({"Not/A/Metric": 1}) == {}


def test_aliases_are_the_birth_order_and_every_value_has_a_metric(tmp_path: Path) -> None:
    service = GatewayService(demo_profile("modbus", tmp_path, 0, "lab-rig-2axis"))
    values = crane_values(service.snapshot())  # before any cycle: the not-started record
    names = [spec.name for spec in metric_specs(["trolley", "bridge"])]
    assert len(set(names)) == len(names)
    assert set(values) == set(names)
    assert values["State"] == "DISABLED"


# -- the buffer -----------------------------------------------------------------------------


def report(i: int) -> BufferedReport:
    return BufferedReport(device="crane-a", timestamp_ms=1_000 + i, values={"RopeLength": i})


def stamps(buffer: ReportBuffer) -> list[int]:
    return [r.timestamp_ms for r in buffer.records()]


def test_buffer_keeps_order_across_a_restart_and_skips_a_torn_line(tmp_path: Path) -> None:
    buffer = ReportBuffer(tmp_path, 1_000_000)
    for i in range(50):
        buffer.append(report(i))
    segment = sorted(tmp_path.iterdir())[-1]
    with segment.open("a") as handle:
        handle.write('{"device": "crane-a", "timest')  # a crash in the middle of a write
    again = ReportBuffer(tmp_path, 1_000_000)
    again.append(report(50))  # into a new segment, not after the torn line
    assert stamps(ReportBuffer(tmp_path, 1_000_000)) == [1_000 + i for i in range(51)]
    assert again.dropped == 0
    assert stamps(again) == [1_000 + i for i in range(51)]
    assert again.dropped == 1  # the torn line, counted when the replay met it
    again.clear()
    assert list(tmp_path.iterdir()) == []
    assert len(ReportBuffer(tmp_path, 1_000_000)) == 0


def test_buffer_bound_drops_the_oldest_segment_and_counts_it(tmp_path: Path) -> None:
    line = len(report(0).line())
    buffer = ReportBuffer(tmp_path, 8192)
    for i in range(800):
        buffer.append(report(i))
    on_disk = sum(path.stat().st_size for path in tmp_path.iterdir())
    assert buffer.size_bytes <= 8192 and on_disk == buffer.size_bytes
    assert buffer.size_bytes > 8192 * 7 // 8 - line  # dropped by eighths, not more
    kept = stamps(buffer)
    assert buffer.dropped + len(kept) == 800
    assert kept == list(range(1_800 - len(kept), 1_800))  # the newest, in order, no gap
    assert stamps(ReportBuffer(tmp_path, 8192)) == kept
    assert len(ReportBuffer(tmp_path, 4096)) <= 4096 // line  # a smaller bound, on load


# -- sequence numbers -----------------------------------------------------------------------


def test_seq_wraps_at_256_and_bd_seq_starts_at_0(tmp_path: Path) -> None:
    service = GatewayService(demo_profile("modbus", tmp_path, 0, "lab-rig-2axis"))
    actions = Actions(EventLog(), AuditLog(tmp_path / "audit.jsonl"))
    node = SparkplugNode(
        SparkplugConfig(), [NorthCrane("crane-a", service)], NorthCommands(actions, "mqtt", False)
    )
    assert node.bd_seq == 0
    seqs = [node._next_seq() for _ in range(600)]
    assert seqs[:3] == [0, 1, 2] and seqs[255:258] == [255, 0, 1] and max(seqs) == 255


def test_two_cranes_may_not_share_a_device_id(tmp_path: Path) -> None:
    service = GatewayService(demo_profile("modbus", tmp_path, 0, "lab-rig-2axis"))
    actions = Actions(EventLog(), AuditLog(tmp_path / "audit.jsonl"))
    cranes = [NorthCrane("crane-a", service), NorthCrane("crane-a", service)]
    with pytest.raises(ValueError, match="share a name"):
        SparkplugNode(SparkplugConfig(), cranes, NorthCommands(actions, "mqtt", False))


def test_a_north_command_is_recorded_by_its_own_crane(tmp_path: Path) -> None:
    """On a site each crane's Stop from the north lands in that crane's events and audit
    lines, as its REST Stop does; neither the other crane's nor the view's see it. (The
    cycles are not running here: the Stop is refused, and the refusal is what is recorded.)"""
    audit = AuditLog(tmp_path / "audit.jsonl")
    logs = {name: EventLog() for name in ("bay-1", "bay-2", "view")}
    own = {name: Actions(logs[name], audit.for_crane(name)) for name in ("bay-1", "bay-2")}
    view = Actions(logs["view"], audit)
    cranes = {}
    for name, acts in own.items():
        (tmp_path / name).mkdir()
        profile = demo_profile("modbus", tmp_path / name, 0)
        cranes[name] = NorthCrane(name, GatewayService(profile), acts)
    outcome = NorthCommands(view, "mqtt", False).stop(
        cranes["bay-2"], Identity("ann", Role.OPERATOR)
    )
    assert not outcome.sent
    texts = {name: [e.text for e in log.since().events] for name, log in logs.items()}
    assert texts["bay-1"] == [] and texts["view"] == []
    assert any("mqtt:bay-2/stop" in text for text in texts["bay-2"]), texts
    assert {record.crane for record in read_audit(tmp_path / "audit.jsonl")} == {"bay-2"}

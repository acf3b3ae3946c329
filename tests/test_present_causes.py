"""The causes present beside the latched fault, in virtual time against the soft-PLC.

The gateway latches the first cause of a cascade and keeps it; what is wrong *now* is the
supervisor's ``present`` list (code, axes, since when), also written to the PLC as a bit
mask (``present_causes``). A cycle that stalls past the PLC's watchdog latches
CYCLE_STALLED; the trip it caused is present as PLC_WATCHDOG_TRIPPED where the map has the
soft-PLC's watchdog-trip bit (the bundled lab-rig maps), and as the collective drive fault
where it has not. A reset whose pulse ends with a cause still there leaves the fault
latched and is counted (``resets_blocked``), whoever asked for it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gateway.codes import FaultCode
from gateway.control.present_causes import CAUSE_BITS, PresentCause, codes_of, mask_of
from gateway.control.supervisor import Supervisor
from gateway.events import EventLog
from gateway.plc.signals import AxisInputs, PlcInputs
from gateway.profiles import Profile, load_profile
from gateway.service import ServiceSnapshot
from gateway.state_events import StateEvents
from sim_plant.virtual_rig import VirtualRig
from tests.api_support import offline_service
from tests.virtual_support import LAB_RIG, TRANSPORTS, fault, lab_rig, press_until_cruising

STALL_S = 0.5  # frozen longer than the PLC's 200 ms watchdog


def present(rig: VirtualRig) -> set[FaultCode]:
    return {cause.code for cause in rig.status.present}


def without_watchdog_bit(transport: str, directory: Path) -> Profile:
    """The lab rig's map as it was before the watchdog-trip bit: the trip is folded into
    the drive-fault bit (the soft-PLC's collective fault)."""
    text = LAB_RIG[transport].read_text()
    stripped = re.sub(r"^.*plc_watchdog_tripped.*\n", "", text, flags=re.M)
    assert stripped != text
    path = directory / f"lab-rig-{transport}.toml"
    path.write_text(stripped)
    return load_profile(path)


async def stall(rig: VirtualRig) -> None:
    rig.freeze_gateway()
    await rig.run_for(STALL_S)
    assert rig.state().watchdog_tripped
    rig.thaw_gateway()
    await rig.run_for(0.1)


def test_the_bit_table_is_fixed_and_one_register_wide() -> None:
    assert len(CAUSE_BITS) <= 16 and len(set(CAUSE_BITS)) == len(CAUSE_BITS)
    assert all(code.latched for code in CAUSE_BITS)
    assert CAUSE_BITS[0] is FaultCode.LINK_LOST and CAUSE_BITS[3] is FaultCode.DRIVE_FAULT
    assert CAUSE_BITS[11] is FaultCode.PLC_WATCHDOG_TRIPPED
    both = (FaultCode.DRIVE_FAULT, FaultCode.PLC_WATCHDOG_TRIPPED)
    assert mask_of(both) == 0b1000_0000_1000 and codes_of(0b1000_0000_1000) == both


@pytest.mark.parametrize("transport", TRANSPORTS)
async def test_a_stall_then_a_drive_fault_keeps_the_first_and_shows_both(transport: str) -> None:
    async with VirtualRig(lab_rig(transport)) as rig:
        await press_until_cruising(rig)
        await stall(rig)
        assert fault(rig) is FaultCode.CYCLE_STALLED  # the first cause of the cascade
        assert present(rig) == {FaultCode.PLC_WATCHDOG_TRIPPED}  # the map names the trip
        tripped = rig.status.present[0]
        assert tripped.axes == () and 0.0 <= tripped.age_s <= 0.1 + 1e-9
        assert rig.outputs().fault_code == FaultCode.CYCLE_STALLED
        assert rig.plc.image.outputs.present_causes == mask_of([FaultCode.PLC_WATCHDOG_TRIPPED])

        rig.operate("drive_fault")
        await rig.run_until(lambda: FaultCode.DRIVE_FAULT in present(rig), 1, "drive fault seen")
        assert fault(rig) is FaultCode.CYCLE_STALLED  # a later cause never replaces it
        drive = next(c for c in rig.status.present if c.code is FaultCode.DRIVE_FAULT)
        assert drive.axes == ("trolley",)

        # The pulse acknowledges the trip; the drive's fault, its cause still there, stays.
        rig.request_reset()
        await rig.run_for(0.4)
        assert fault(rig) is FaultCode.CYCLE_STALLED
        assert present(rig) == {FaultCode.DRIVE_FAULT} and rig.status.resets_blocked == 1
        assert not rig.state().watchdog_tripped

        rig.operate("drive_fault_clear")
        rig.release("forward")
        rig.request_reset()
        await rig.run_until(lambda: fault(rig) is FaultCode.NONE, 1, "reset")
        assert present(rig) == set() and rig.status.resets_blocked == 1
        assert rig.plc.image.outputs.present_causes == 0


async def test_a_map_without_the_bit_shows_the_trip_as_the_drive_fault(tmp_path: Path) -> None:
    async with VirtualRig(without_watchdog_bit("modbus", tmp_path)) as rig:
        await press_until_cruising(rig)
        await stall(rig)
        assert fault(rig) is FaultCode.CYCLE_STALLED
        assert present(rig) == {FaultCode.DRIVE_FAULT}  # today's collective bit, unchanged


async def test_a_link_loss_then_a_drive_fault_keeps_the_link() -> None:
    async with VirtualRig(lab_rig("modbus")) as rig:
        await press_until_cruising(rig)
        rig.link.unplug()
        await rig.run_until(lambda: fault(rig) is FaultCode.LINK_LOST, 1, "link lost")
        assert present(rig) == {FaultCode.LINK_LOST}
        rig.operate("drive_fault")  # the drive trips while the gateway cannot see it
        rig.link.plug()
        await rig.run_until(lambda: FaultCode.LINK_LOST not in present(rig), 2, "link back")
        assert fault(rig) is FaultCode.LINK_LOST  # the first cause stays latched
        assert present(rig) == {FaultCode.DRIVE_FAULT}  # what stands in a reset's way now


def _reading(**crane: object) -> PlcInputs:
    axis = AxisInputs(drive_ready=True, drive_fault=bool(crane.pop("drive_fault", False)))
    fields: dict[str, object] = {"estop_ok": True, "remote_enable": True, "rope_length_m": 1.0}
    return PlcInputs.model_validate(fields | crane | {"axes": {"trolley": axis}})


@pytest.mark.parametrize(
    ("first_reading", "latched"),
    [
        ({"plc_watchdog_tripped": True}, FaultCode.PLC_WATCHDOG_TRIPPED),  # the bit names it
        ({"plc_watchdog_tripped": True, "drive_fault": True}, FaultCode.PLC_WATCHDOG_TRIPPED),
        ({"drive_fault": True}, FaultCode.DRIVE_FAULT),  # a map without the bit: the collective
    ],
)
def test_after_a_restart_the_trip_is_latched_as_what_it_is(
    first_reading: dict[str, object], latched: FaultCode
) -> None:
    """A gateway that starts against a PLC whose watchdog tripped (the gateway before it
    died) latches the trip itself, not the drive fault a collective bit would say."""
    supervisor = Supervisor(lab_rig("modbus"))
    supervisor.step(0.0, _reading(**first_reading))
    assert supervisor.fault is latched
    assert {cause.code for cause in supervisor.status.present} >= {latched}


def test_no_reading_reports_nothing_until_the_first_connection_attempt_ended() -> None:
    supervisor = Supervisor(lab_rig("modbus"))
    supervisor.link_pending = True
    supervisor.step(0.0, None)
    status = supervisor.status
    assert (status.fault, status.refusal, status.present) == (FaultCode.NONE, FaultCode.NONE, ())
    supervisor.link_pending = False  # the attempt failed: reported, still not latched
    supervisor.step(0.02, None)
    assert (supervisor.status.fault, supervisor.status.refusal) == (
        FaultCode.NONE,
        FaultCode.LINK_LOST,
    )


def test_causes_appearing_and_clearing_and_a_blocked_plc_reset_are_events(tmp_path: Path) -> None:
    base = offline_service(tmp_path).snapshot()
    link_lost = base.supervisor.model_copy(
        update={"fault": FaultCode.LINK_LOST, "fault_text": "PLC link lost"}
    )
    drive = PresentCause(
        code=FaultCode.DRIVE_FAULT, text="drive fault", axes=("trolley",), since_s=3.0, age_s=0.0
    )

    def with_status(**update: object) -> ServiceSnapshot:
        return base.model_copy(update={"supervisor": link_lost.model_copy(update=update)})

    log = EventLog(clock=lambda: 1000.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    for snapshot in (
        with_status(),
        with_status(present=(drive,)),
        with_status(present=(drive,), resets_blocked=1),  # the pendant's reset, blocked
        with_status(),
    ):
        watch.update(snapshot)
    got = [(e.kind, e.severity, e.text, e.who) for e in log.since().events if e.kind != "state"]
    assert got[1:] == [
        ("cause", "warning", "present now: drive fault (trolley) (code 4)", "gateway"),
        (
            "reset",
            "warning",
            "reset did not clear fault 1 (PLC link lost): still present: "
            "code 4: drive fault (trolley)",
            "plc",
        ),
        ("cause", "info", "no longer present: drive fault (trolley) (code 4)", "gateway"),
    ]

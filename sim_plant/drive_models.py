"""A travel drive as the soft-PLC's program sees it: one of three models, chosen by
``[simulator.drive] model`` (another axis's by its own table's ``drive``, else the same).

Each joins the PLC's decision for the scan (`DriveCommand`: run permitted, quick stop) to the
ramp and motor physics of `sim_plant.inverter`:

- ``lab_inverter`` (default): the lab rig's inverter, driven by the setpoint and run bit the
  PLC program passes on; its fault is latched in the inverter.
- ``sinamics_telegram1``: the PLC passes the gateway's STW1/HSW to the drive as written
  (`sim_plant.sinamics` decides), except that it withholds ON (bit 0) while it does not
  permit the gateway to run, opens OFF3 (bit 2) on e-stop, and adds an acknowledge pulse
  (bit 7) on the operator's reset; every gateway write is a telegram for the drive's p2040
  monitoring; ZSW1/HIW are served where ``[simulator.sinamics]`` says, and are what the
  soft-PLC reports as drive ready (bit 0), operation enabled (bit 2) and fault (bit 3).
- ``delta_vfd``: the PLC passes 2000H-2002H to the drive (`sim_plant.delta_vfd`), writing
  "stop" into bits 1-0 while it does not permit the gateway to run, quick-stopping on e-stop
  (the drive's hard-wired external fault input) and adding a reset pulse on the operator's
  reset; the PLC's own status bits (drive ready, collective fault) follow the drive's error
  code, and 2100H/2101H are mirrored where configured.
"""

from __future__ import annotations

from collections.abc import Sequence

from gateway.plc.maps import ModbusMap, RegisterBlock
from gateway.plc.signal_names import TROLLEY, AxisName
from sim_plant.config import DriveConfig, SimConfig, axis_table
from sim_plant.delta_vfd import RESET, RUN_BITS, STOP, DeltaConfig, DeltaVfd
from sim_plant.inverter import Inverter
from sim_plant.plc_logic import DriveCommand
from sim_plant.process_image import ProcessImage
from sim_plant.sinamics import (
    ACKNOWLEDGE,
    NO_OFF3,
    ON,
    RampDemand,
    SinamicsConfig,
    State,
    Telegram1Drive,
)

_SINAMICS_STATE_TEXT = {
    State.FAULT: "fault",
    State.SWITCHING_ON_INHIBITED: "S1 switching on inhibited",
    State.READY_TO_SWITCH_ON: "S2 ready to switch on",
    State.READY_TO_OPERATE: "S3 ready to operate",
    State.OPERATION_ENABLED: "S4 operation enabled",
    State.SWITCHING_OFF: "S5 switching off",
}


def _signed(word: int) -> int:
    return word - 0x10000 if word & 0x8000 else word


class LabDrive:
    """The lab rig's inverter: it does what the PLC program's command says."""

    model = "lab_inverter"

    def __init__(self, inverter: Inverter) -> None:
        self.inverter = inverter

    @property
    def fault(self) -> bool:
        return self.inverter.fault

    @property
    def fault_cause(self) -> bool:
        return self.inverter.fault_cause

    @property
    def ready(self) -> bool:
        return self.inverter.ready

    @property
    def state_text(self) -> str:
        return "fault" if self.fault else "ready"

    @property
    def fault_code(self) -> int:
        return int(self.fault)

    def inject_fault(self, active: bool) -> None:
        self.inverter.inject_fault(active)

    def reset_fault(self) -> None:
        self.inverter.reset_fault()

    def step(self, command: DriveCommand, now_s: float, image: ProcessImage) -> None:
        del now_s, image
        self.inverter.step(*command)

    def publish(self, words: dict[int, int]) -> dict[str, bool]:
        """The axis's inputs the drive itself reports under their generic names
        (``gateway.plc.signals.AxisInputs``: none here, the PLC program does), and its whole status
        words into ``words`` (address -> word; none here)."""
        del words
        return {}


def _ramp(inverter: Inverter, demand: RampDemand) -> None:
    if demand.ramp == "quick":
        inverter.step(0.0, False, True)
    elif demand.ramp == "hold":
        inverter.step(0.0, True, False, hold=True)
    else:
        inverter.step(demand.setpoint_hz, True, False)


class SinamicsDrive:
    """A SINAMICS on telegram 1 behind a PLC that passes STW1/HSW and ZSW1/HIW through."""

    model = "sinamics_telegram1"

    def __init__(self, inverter: Inverter, config: SinamicsConfig) -> None:
        self.inverter = inverter
        self.config = config
        self.machine = Telegram1Drive(config)
        self._writes_seen = 0
        self._acknowledge_pulse = False

    @property
    def fault(self) -> bool:
        return self.machine.fault

    @property
    def fault_cause(self) -> bool:
        return self.machine.fault_cause

    @property
    def ready(self) -> bool:
        return not self.machine.fault

    @property
    def state_text(self) -> str:
        return _SINAMICS_STATE_TEXT[self.machine.state]

    @property
    def fault_code(self) -> int:
        return self.machine.fault_code

    def inject_fault(self, active: bool) -> None:
        self.machine.inject_fault(active)

    def reset_fault(self) -> None:
        """The PLC's reset: an acknowledge pulse in the next telegram it passes on."""
        self._acknowledge_pulse = True

    def step(self, command: DriveCommand, now_s: float, image: ProcessImage) -> None:
        words = image.output_words
        stw1 = words.get(self.config.stw1_register, 0)
        if not command.run:
            stw1 &= ~ON
        if command.quick_stop:
            stw1 &= ~NO_OFF3
        if self._acknowledge_pulse:
            stw1 |= ACKNOWLEDGE
            self._acknowledge_pulse = False
        telegram = image.output_writes != self._writes_seen
        self._writes_seen = image.output_writes
        hsw = _signed(words.get(self.config.hsw_register, 0))
        _ramp(
            self.inverter, self.machine.update(now_s, stw1, hsw, self.inverter.output_hz, telegram)
        )

    def publish(self, words: dict[int, int]) -> dict[str, bool]:
        output_hz = self.inverter.output_hz
        zsw1 = self.machine.zsw1(output_hz)
        words[self.config.zsw1_register] = zsw1
        words[self.config.hiw_register] = self.machine.hiw(output_hz)
        return {
            "drive_ready": bool(zsw1 & 0b1),
            "drive_enabled": bool(zsw1 & 0b100),
            "drive_fault": bool(zsw1 & 0b1000),
        }


class DeltaDrive:
    """A Delta VFD behind a PLC that mirrors its 2000H-2002H command block."""

    model = "delta_vfd"

    def __init__(self, inverter: Inverter, config: DeltaConfig) -> None:
        self.inverter = inverter
        self.config = config
        self.vfd = DeltaVfd(config)
        self._reset_pulse = False

    @property
    def fault(self) -> bool:
        return self.vfd.fault

    @property
    def fault_cause(self) -> bool:
        return self.vfd.fault_cause

    @property
    def ready(self) -> bool:
        return not self.vfd.fault

    @property
    def state_text(self) -> str:
        if self.vfd.fault:
            return f"fault (error code {self.vfd.error_code})"
        return "running" if self.vfd.running else "stopped"

    @property
    def fault_code(self) -> int:
        return self.vfd.error_code

    def inject_fault(self, active: bool) -> None:
        self.vfd.inject_fault(active)

    def reset_fault(self) -> None:
        """The PLC's reset: a reset pulse in 2002H."""
        self._reset_pulse = True

    def step(self, command: DriveCommand, now_s: float, image: ProcessImage) -> None:
        del now_s
        words, config = image.output_words, self.config
        word = words.get(config.command_register, 0)
        if not command.run:
            word = (word & ~RUN_BITS) | STOP
        control = words.get(config.control_register, 0)
        if self._reset_pulse:
            control |= RESET
            self._reset_pulse = False
        demand = self.vfd.update(word, words.get(config.frequency_register, 0), control)
        _ramp(self.inverter, RampDemand(0.0, "quick") if command.quick_stop else demand)

    def publish(self, words: dict[int, int]) -> dict[str, bool]:
        if self.config.error_register is not None:
            words[self.config.error_register] = self.vfd.error_word()
        if self.config.status_register is not None:
            words[self.config.status_register] = self.vfd.status_word(self.inverter.output_hz)
        return {}


DriveModel = LabDrive | SinamicsDrive | DeltaDrive


def make_drive(config: SimConfig, axis: AxisName = TROLLEY) -> DriveModel:
    """``axis``'s drive: the model its ``drive`` table names (``[simulator.drive]``, or the
    axis's own table's), around a fresh inverter."""
    drive, sinamics, delta = _drive_tables(config, axis)
    inverter = Inverter(drive, config.step_s)
    if drive.model == "sinamics_telegram1":
        return SinamicsDrive(inverter, sinamics)
    if drive.model == "delta_vfd":
        return DeltaDrive(inverter, delta)
    return LabDrive(inverter)


def _drive_tables(
    config: SimConfig, axis: AxisName
) -> tuple[DriveConfig, SinamicsConfig, DeltaConfig]:
    if axis == TROLLEY:
        return config.drive, config.sinamics, config.delta
    own = config.axis(axis)
    return config.drive_of(axis), own.sinamics, own.delta


def _inside(block: RegisterBlock, address: int) -> bool:
    """Whether ``address`` is a holding register of ``block``: within its declared span, or
    (a block without one) a register one of its entries occupies."""
    if block.start is not None and block.count is not None:
        return block.start <= address < block.start + block.count
    return any(e.table == "holding" and e.at <= address < e.at + e.width for e in block.entries)


def register_problem(
    config: SimConfig, modbus_map: ModbusMap | None, axes: Sequence[AxisName] | None = None
) -> str | None:
    """Why the drive models of ``axes`` (default: the trolley and every axis ``config`` has
    a table for) cannot be served with ``modbus_map`` (None: they can): a vendor drive reads
    its command words from its axis's outputs block and answers in its inputs block."""
    for axis in axes if axes is not None else (TROLLEY, *config.travel_axes()):
        table = axis_table(axis)
        drive, sinamics, delta = _drive_tables(config, axis)
        model = drive.model
        if model == "lab_inverter":
            continue
        outputs, inputs = _axis_blocks(modbus_map, axis)
        if modbus_map is None:
            return f"{table}.drive.model = '{model}' acts on Modbus registers: serve --modbus"
        if outputs is None or inputs is None:
            return f"{table}.drive.model = '{model}': the map has no blocks of axis '{axis}'"
        if model == "sinamics_telegram1":
            where, wanted = (
                f"{table}.sinamics",
                [
                    ("stw1_register", sinamics.stw1_register, outputs),
                    ("hsw_register", sinamics.hsw_register, outputs),
                    ("zsw1_register", sinamics.zsw1_register, inputs),
                    ("hiw_register", sinamics.hiw_register, inputs),
                ],
            )
        else:
            where, wanted = (
                f"{table}.delta",
                [
                    ("command_register", delta.command_register, outputs),
                    ("frequency_register", delta.frequency_register, outputs),
                    ("control_register", delta.control_register, outputs),
                ],
            )
            wanted += [
                (name, address, inputs)
                for name, address in (
                    ("error_register", delta.error_register),
                    ("status_register", delta.status_register),
                )
                if address is not None
            ]
        for name, address, block in wanted:
            if not _inside(block, address):
                kind = "outputs" if block is outputs else "inputs"
                if block.start is None or block.count is None:
                    return f"{where}.{name} = {address} is no holding register of the {kind}"
                end = block.start + block.count - 1
                return (
                    f"{where}.{name} = {address} is outside the {kind} block {block.start}..{end}"
                )
    return None


def _axis_blocks(
    modbus_map: ModbusMap | None, axis: AxisName
) -> tuple[RegisterBlock | None, RegisterBlock | None]:
    """``axis``'s outputs and inputs blocks in ``modbus_map`` (None where it has none)."""
    if modbus_map is None:
        return None, None
    if axis == TROLLEY:
        return modbus_map.outputs, modbus_map.inputs
    blocks = modbus_map.bridge if axis == "bridge" else modbus_map.axes.get(axis)
    return (blocks.outputs, blocks.inputs) if blocks is not None else (None, None)

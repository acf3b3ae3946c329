"""Signal maps: where each process-image signal lives on the wire, as a profile states it.

The same map drives both ends (the gateway's client and the soft-PLC's server), so a
profile that passes validation here is served and read identically. Nothing about
register addresses or node names is written in code.

What each wire type holds is stated here once, for the codecs and for the profile's own
check that its largest setpoints fit their registers: a value the codec cannot write must be
refused when the profile is loaded, not found every cycle while the crane runs.
"""

from __future__ import annotations

import itertools
from typing import Literal, Self
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.bounds import Bound, Count, Flag, Loc, Real
from gateway.loopback import is_loopback
from gateway.plc.raw_values import scaled, scaled_integer
from gateway.plc.signal_names import Kind, check_axis_name, parse

RegisterType = Literal["bit", "bits", "uint16", "int16", "uint32", "int32", "float32"]
REGISTER_WIDTH: dict[str, int] = {
    "bit": 1,
    "bits": 1,
    "uint16": 1,
    "int16": 1,
    "uint32": 2,
    "int32": 2,
    "float32": 2,
}
_BIT_TYPES = ("bit", "bits")
REGISTER_RANGES: dict[str, tuple[int, int]] = {
    "uint16": (0, 0xFFFF),
    "int16": (-0x8000, 0x7FFF),
    "uint32": (0, 0xFFFF_FFFF),
    "int32": (-0x8000_0000, 0x7FFF_FFFF),
}
FLOAT32_MAX = 3.4028234663852886e38
ADDRESS_SPACE = 0x1_0000  # Modbus holding registers 0..65535
SCALE = Bound(1e-6, 1e4, "engineering units per raw unit")


def _check_float32(signal: str | None, value: float, scale: float) -> None:
    if abs(scaled(signal, value, scale)) > FLOAT32_MAX:
        raise ValueError(f"'{signal}': {value} is beyond the range of a 32-bit float")


class RegisterEntry(BaseModel):
    """One signal in a holding-register block.

    ``value_in_units = raw * scale``. A ``bit`` entry occupies one bit of a register and
    a ``bits`` entry an unsigned field of ``bits`` bits from bit ``bit`` up (a payload id
    in the top four bits of a status word); several bit and bits entries may share a
    register (status word, control word). An entry with ``constant`` and no ``signal`` is
    a bit or word the gateway always writes with that value (for example the OFF2/OFF3
    bits of a SINAMICS STW1 that must stay 1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str | None = None
    address: Count = Field(ge=0, le=ADDRESS_SPACE - 1)
    type: RegisterType = "uint16"
    bit: Count | None = Field(
        default=None, ge=0, le=15, description="the bit of a 'bit', the lowest bit of a 'bits'"
    )
    bits: Count | None = Field(default=None, ge=1, le=16, description="width of a 'bits' field")
    scale: Real = SCALE.field("value_in_units = raw * scale", 1.0)
    constant: Count | None = Field(default=None, description="must fit the entry's type")
    invert: Flag = Field(default=False, description="bit is active-low")

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (self.type in _BIT_TYPES) != (self.bit is not None):
            raise ValueError("'bit' is required for types 'bit' and 'bits' and only allowed there")
        if (self.type == "bits") != (self.bits is not None):
            raise ValueError(
                "'bits' (the field's width) is required for type 'bits' and only allowed there"
            )
        if self.type == "bits" and self.invert:
            raise ValueError("'invert' is for type 'bit'; a 'bits' field is a plain number")
        span = self.bit_span
        if span is not None and span.stop > 16:
            raise ValueError(
                f"'bits': {self.bits} bits from bit {self.bit} end at bit {span.stop - 1}, "
                "beyond the register's 16 bits"
            )
        if (self.signal is None) == (self.constant is None):
            raise ValueError("give exactly one of 'signal' or 'constant'")
        if self.constant is not None:
            if self.type == "bit" and self.constant not in (0, 1):
                raise ValueError(f"a 'bit' constant is 0 or 1, not {self.constant}")
            if self.type != "bit":
                self.check_value(self.constant)
        return self

    @property
    def width(self) -> int:
        return REGISTER_WIDTH[self.type]

    @property
    def label(self) -> str:
        return self.signal or f"constant@{self.address}"

    def raw_integer(self, value: float | int | bool) -> int:
        """The integer a 'bits' or integer-word entry holds for ``value``; ValueError naming
        the signal if it does not fit (a drive must never be sent a wrapped setpoint)."""
        if self.type == "bits":
            kind, bounds = f"{self.bits}-bit field", (0, (1 << (self.bits or 1)) - 1)
        else:
            kind, bounds = self.type, REGISTER_RANGES[self.type]
        return scaled_integer(self.label, value, self.scale, kind, bounds, "register")

    def check_value(self, value: float) -> None:
        """Raise ValueError unless the codec can write ``value`` (in units) to this entry."""
        if self.type == "bit":
            raise ValueError(f"'{self.label}' is a single bit: it cannot carry {value}")
        if self.type == "float32":
            _check_float32(self.label, value, self.scale)
        else:
            self.raw_integer(value)

    @property
    def bit_span(self) -> range | None:
        """The bits a 'bit' or 'bits' entry occupies in its register; None for word types."""
        if self.bit is None:
            return None
        return range(self.bit, self.bit + (self.bits or 1))


class RegisterBlock(BaseModel):
    """A contiguous run of holding registers read or written in one request."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    start: Count = Field(ge=0, le=ADDRESS_SPACE - 1)
    count: Count = Field(ge=1, le=123, description="registers; Modbus reads at most 123")
    entries: tuple[RegisterEntry, ...]

    @model_validator(mode="after")
    def _within_address_space(self) -> Self:
        if self.start + self.count > ADDRESS_SPACE:
            raise ValueError(
                f"registers {self.start}..{self.start + self.count - 1} run past 65535"
            )
        return self

    def check(self, kind: Kind, what: str) -> None:
        """Raise ValueError when an entry is unknown, outside the block or overlaps another."""
        words: dict[int, str] = {}
        bits: dict[tuple[int, int], str] = {}
        for entry in self.entries:
            label = entry.label
            if entry.signal is not None:
                try:
                    parse(entry.signal, kind)
                except ValueError as error:
                    raise ValueError(f"{what}: {error}") from None
            end = entry.address + entry.width
            if entry.address < self.start or end > self.start + self.count:
                raise ValueError(
                    f"{what}: '{label}' at {entry.address} lies outside the block "
                    f"{self.start}..{self.start + self.count - 1}"
                )
            span = entry.bit_span
            if span is not None:
                for bit in span:
                    other = words.get(entry.address) or bits.get((entry.address, bit))
                    if other is not None:
                        raise ValueError(
                            f"{what}: '{label}' overlaps '{other}' "
                            f"(register {entry.address}, bit {bit})"
                        )
                    bits[(entry.address, bit)] = label
                continue
            for address in range(entry.address, end):
                other = words.get(address) or next(
                    (name for (a, _), name in bits.items() if a == address), None
                )
                if other is not None:
                    raise ValueError(f"{what}: '{label}' overlaps '{other}' (register {address})")
                words[address] = label


class ModbusAxisBlocks(BaseModel):
    """A further travel axis's registers (``[plc.modbus.bridge]``, ``[plc.modbus.axes.<name>]``),
    in blocks of their own.

    A two-axis PLC usually keeps each axis's words together (the lab map mirrors the
    trolley's layout 40 registers up), so the axis gets its own input, output and sensor
    blocks rather than stretching the trolley's over the gap between them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    inputs: RegisterBlock
    outputs: RegisterBlock
    sensors: RegisterBlock | None = None


Blocks = list[tuple[Loc, RegisterBlock]]


class ModbusMap(BaseModel):
    """Modbus TCP transport and register map of one PLC."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: Count = Field(default=502, ge=1, le=65535)
    unit_id: Count = Field(default=1, ge=0, le=255)
    word_order: Literal["high_first", "low_first"] = "high_first"
    inputs: RegisterBlock
    outputs: RegisterBlock
    sensors: RegisterBlock | None = None
    bridge: ModbusAxisBlocks | None = Field(
        default=None, description="the bridge axis's blocks on a two-axis crane"
    )
    axes: dict[str, ModbusAxisBlocks] = Field(
        default_factory=dict, description="blocks of further travel axes, by axis name"
    )

    @model_validator(mode="after")
    def _check_blocks(self) -> Self:
        for name in self.axes:
            check_axis_name(name)
        kinds: tuple[Kind, ...] = ("inputs", "outputs", "sensors")
        for kind in kinds:
            for loc, block in self._blocks(kind):
                block.check(kind, ".".join(str(part) for part in loc))
        spans = sorted(
            (block.start, block.start + block.count, ".".join(str(part) for part in loc))
            for loc, block in self.all_blocks()
        )
        for (_, end, name), (start, _, other) in itertools.pairwise(spans):
            if start < end:
                raise ValueError(f"{other}: block starts at {start}, inside {name}")
        return self

    def _blocks(self, kind: Literal["inputs", "outputs", "sensors"]) -> Blocks:
        found: Blocks = []
        owners: list[tuple[Loc, ModbusMap | ModbusAxisBlocks | None]] = [
            ((), self),
            (("bridge",), self.bridge),
            *((("axes", name), blocks) for name, blocks in self.axes.items()),
        ]
        for prefix, owner in owners:
            block = getattr(owner, kind) if owner is not None else None
            if block is not None:
                found.append(((*prefix, kind), block))
        return found

    def input_blocks(self) -> Blocks:
        """Every block the gateway reads inputs from, with its location in the map."""
        return self._blocks("inputs")

    def output_blocks(self) -> Blocks:
        return self._blocks("outputs")

    def sensor_blocks(self) -> Blocks:
        return self._blocks("sensors")

    def all_blocks(self) -> Blocks:
        return [*self.input_blocks(), *self.output_blocks(), *self.sensor_blocks()]

    def signals(self) -> set[str]:
        """Every signal the map carries."""
        return {e.signal for _, b in self.all_blocks() for e in b.entries if e.signal}

    def signals_of(self, kind: Kind) -> set[str]:
        """The signals of one kind the map carries."""
        return {e.signal for _, b in self._blocks(kind) for e in b.entries if e.signal}

    def output_entry(self, signal: str) -> tuple[Loc, RegisterEntry] | None:
        """The output entry of ``signal`` and where it is in the map, or None."""
        for loc, block in self.output_blocks():
            for index, entry in enumerate(block.entries):
                if entry.signal == signal:
                    return (*loc, "entries", index), entry
        return None


OpcUaType = Literal["Boolean", "Double", "Float", "Int16", "UInt16", "Int32", "UInt32"]
NODE_RANGES: dict[OpcUaType, tuple[int, int]] = {
    "Int16": (-0x8000, 0x7FFF),
    "UInt16": (0, 0xFFFF),
    "Int32": (-0x8000_0000, 0x7FFF_FFFF),
    "UInt32": (0, 0xFFFF_FFFF),
}


class NodeEntry(BaseModel):
    """One signal as an OPC UA variable with a string NodeId in the map's namespace."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str
    node: str = Field(min_length=1)
    type: OpcUaType = "Double"
    scale: Real = SCALE.field("value_in_units = raw * scale", 1.0)

    def raw_integer(self, value: float | int | bool) -> int:
        """The integer an integer node holds for ``value``; ValueError if it does not fit."""
        bounds = NODE_RANGES[self.type]
        return scaled_integer(self.signal, value, self.scale, self.type, bounds, "node")

    def check_value(self, value: float) -> None:
        """Raise ValueError unless the codec can write ``value`` (in units) to this node."""
        if self.type == "Boolean":
            raise ValueError(f"'{self.signal}' is a Boolean node: it cannot carry {value}")
        if self.type == "Double":
            scaled(self.signal, value, self.scale)
        elif self.type == "Float":
            _check_float32(self.signal, value, self.scale)
        else:
            self.raw_integer(value)


class OpcUaSecurity(BaseModel):
    """Client security: a secure policy that authenticates the server, or None on loopback.

    Encryption alone proves nothing about who is at the other end: a secure policy needs
    the server's certificate pinned (``server_certificate``, matched byte for byte) or a
    ``trust_list`` folder of trusted CA or server certificates it must validate against;
    otherwise any server with any certificate would get the user name and password. Policy
    None sends everything in the clear, so it never carries a user name or password, and
    it is for a loopback endpoint unless ``allow_insecure`` says the network is trusted
    (``OpcUaMap`` checks the endpoint; a host name counts as loopback only if every address
    it resolves to is, ``gateway.loopback``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: Literal["None", "Basic256Sha256"] = "None"
    mode: Literal["None", "Sign", "SignAndEncrypt"] = "None"
    certificate: str | None = None
    private_key: str | None = None
    server_certificate: str | None = Field(
        default=None, description="the server's certificate (DER or PEM), pinned"
    )
    trust_list: str | None = Field(
        default=None, description="folder of trusted CA or server certificates (DER or PEM)"
    )
    allow_insecure: bool = Field(
        default=False, description="allow policy None off loopback (a trusted, isolated network)"
    )
    username: str | None = None
    password_env: str | None = Field(
        default=None, description="environment variable holding the password (never the password)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (self.policy == "None") != (self.mode == "None"):
            raise ValueError("policy None goes with mode None, and only with it")
        if self.policy == "None":
            if self.username is not None or self.password_env is not None:
                raise ValueError(
                    "username / password_env: policy None would send them in the clear; "
                    "use a secure policy"
                )
            return self
        if not (self.certificate and self.private_key):
            raise ValueError(f"certificate and private_key are required for policy {self.policy}")
        if not (self.server_certificate or self.trust_list):
            raise ValueError(
                f"server_certificate or trust_list is required for policy {self.policy}: "
                "without one, any server's certificate would be accepted"
            )
        return self

    @property
    def secure(self) -> bool:
        return self.policy != "None"


class OpcUaMap(BaseModel):
    """OPC UA endpoint and node map of one PLC."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    endpoint: str = Field(default="opc.tcp://127.0.0.1:4840/crane", pattern=r"^opc\.tcp://")
    namespace: str = "urn:crane-gateway:softplc"
    security: OpcUaSecurity = OpcUaSecurity()
    inputs: tuple[NodeEntry, ...]
    outputs: tuple[NodeEntry, ...]
    sensors: tuple[NodeEntry, ...] = ()

    @model_validator(mode="after")
    def _check_nodes(self) -> Self:
        seen: set[str] = set()
        nodes: tuple[tuple[tuple[NodeEntry, ...], Kind], ...] = (
            (self.inputs, "inputs"),
            (self.outputs, "outputs"),
            (self.sensors, "sensors"),
        )
        for entries, what in nodes:
            for entry in entries:
                try:
                    parse(entry.signal, what)
                except ValueError as error:
                    raise ValueError(f"{what}: {error}") from None
                if entry.node in seen:
                    raise ValueError(f"{what}: node '{entry.node}' is mapped twice")
                seen.add(entry.node)
        host = urlsplit(self.endpoint).hostname or ""
        if not self.security.secure and not self.security.allow_insecure and not is_loopback(host):
            raise ValueError(
                f"security.policy None is refused for endpoint host {host} (not loopback, "
                "or a name not every address of which is): "
                "use a secure policy, or set security.allow_insecure = true on an isolated network"
            )
        return self

    def signals(self) -> set[str]:
        """Every signal the map carries."""
        return {entry.signal for entry in (*self.inputs, *self.outputs, *self.sensors)}

    def signals_of(self, kind: Kind) -> set[str]:
        """The signals of one kind the map carries."""
        entries: tuple[NodeEntry, ...] = getattr(self, kind)
        return {entry.signal for entry in entries}

    def output_entry(self, signal: str) -> tuple[Loc, NodeEntry] | None:
        """The output node of ``signal`` and where it is in the map, or None."""
        for index, entry in enumerate(self.outputs):
            if entry.signal == signal:
                return ("outputs", index), entry
        return None

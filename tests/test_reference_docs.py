"""docs/reference.md against the code it documents: the codes and the bundled maps.

Two checks that do not share code: the file must be exactly what ``docs/reference.py``
writes today, and, read back as tables, its rows must say what ``gateway/codes.py`` and
the profiles' TOML say (so a generator that lost a row or a column would not pass either).
The last test breaks rows on purpose and shows that each check notices.
"""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path
from types import ModuleType

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.present_causes import CAUSE_BITS

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "docs" / "reference.md"
PROFILES = REPO / "plc_profiles"


def generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_reference", REPO / "docs" / "reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sections(text: str, level: str) -> dict[str, str]:
    """Heading -> body for the headings of one level ("##" or "###")."""
    parts = re.split(rf"^{level} (.+)$", text, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def rows(body: str) -> list[list[str]]:
    """The cells of every table row in ``body`` (header and rule rows left out)."""
    found = []
    for line in body.splitlines():
        if not line.startswith("|") or set(line) <= set("|-"):
            continue
        cells = [cell.strip().strip("`") for cell in line.strip().strip("|").split("|")]
        if cells[0] in ("code", "address", "signal", "bit"):
            continue
        found.append(cells)
    return found


def code_disagreements(text: str) -> list[str]:
    top = sections(text, "##")
    wrong = []
    states = {int(code): name for code, name in rows(top.get("Gateway states", ""))}
    expected_states = {state.value: state.name for state in GatewayState}
    if states != expected_states:
        wrong.append(f"states: {states} != {expected_states}")
    listed = {int(r[0]): tuple(r[1:]) for r in rows(top.get("Fault and refusal codes", ""))}
    for code in FaultCode:
        kind = "" if code == FaultCode.NONE else "fault (latched)" if code.latched else "refusal"
        expected = (code.name, kind, FAULT_TEXT[code])
        if listed.pop(code.value, None) != expected:
            wrong.append(f"code {code.value}: the reference does not say {expected}")
    wrong += [f"code {code}: listed, but not in gateway/codes.py" for code in listed]
    bits = [tuple(r) for r in rows(top.get("Present causes (bit mask)", ""))]
    expected_bits = [
        (str(bit), str(code.value), code.name, FAULT_TEXT[code])
        for bit, code in enumerate(CAUSE_BITS)
    ]
    if bits != expected_bits:
        wrong.append(f"present-causes bits: {bits} != {expected_bits}")
    return wrong


def modbus_rows(link_map: dict) -> list[tuple[str, ...]]:
    found = []

    def walk(table: dict) -> None:
        for value in table.values():
            if isinstance(value, dict) and "entries" in value:
                for entry in value["entries"]:
                    kind = entry.get("type", "uint16")
                    if kind == "bits":
                        bit = f"{entry['bit']}-{entry['bit'] + entry['bits'] - 1}"
                    else:
                        bit = str(entry.get("bit", ""))
                    found.append(
                        (
                            str(entry["address"]),
                            bit,
                            entry.get("signal", f"constant {entry.get('constant')}"),
                            kind,
                            "" if kind in ("bit", "bits") else f"{entry.get('scale', 1.0):g}",
                            "yes" if entry.get("invert") else "",
                        )
                    )
            elif isinstance(value, dict):
                walk(value)

    walk(link_map)
    return sorted(found)


def opcua_rows(link_map: dict) -> list[tuple[str, ...]]:
    return sorted(
        (e["signal"], e["node"], e.get("type", "Double"), f"{e.get('scale', 1.0):g}")
        for direction in ("inputs", "outputs", "sensors")
        for e in link_map.get(direction, [])
    )


def map_disagreements(text: str) -> list[str]:
    maps = sections(text, "###")
    wrong = []
    for path in sorted(PROFILES.glob("*.toml")):
        heading = f"`plc_profiles/{path.name}`"
        body = maps.get(heading)
        if body is None:
            wrong.append(f"{path.name}: no section")
            continue
        same = re.search(r"The same map as `plc_profiles/([\w.-]+)`", body)
        if same:
            body = maps.get(f"`plc_profiles/{same.group(1)}`", "")
        plc = tomllib.loads(path.read_text(encoding="utf-8"))["plc"]
        transport = plc["transport"]
        if transport == "modbus":
            expected = modbus_rows(plc["modbus"])
            listed = sorted((*r[:4], f"{float(r[4]):g}" if r[4] else "", r[5]) for r in rows(body))
        else:
            expected = opcua_rows(plc["opcua"])
            listed = sorted((*r[:3], f"{float(r[3]):g}") for r in rows(body))
        if listed != expected:
            missing = sorted(set(expected) - set(listed))
            extra = sorted(set(listed) - set(expected))
            wrong.append(f"{path.name}: not in the reference {missing}; not in the map {extra}")
    return wrong


def test_the_reference_is_what_the_generator_writes_today() -> None:
    assert REFERENCE.read_text(encoding="utf-8") == generator().render(), (
        "docs/reference.md is out of date: run python docs/reference.py"
    )


def test_the_code_tables_say_what_gateway_codes_says() -> None:
    assert code_disagreements(REFERENCE.read_text(encoding="utf-8")) == []


def test_the_map_tables_say_what_the_bundled_profiles_say() -> None:
    text = REFERENCE.read_text(encoding="utf-8")
    assert "`rope_length_m`" in text  # the tables were found at all
    assert map_disagreements(text) == []


def test_each_check_notices_a_broken_row() -> None:
    text = REFERENCE.read_text(encoding="utf-8")
    generated = generator().render()

    moved = text.replace(
        "| 1 |  | `rope_length_m` | uint16 | 0.001 |",
        "| 2 |  | `rope_length_m` | uint16 | 0.001 |",
        1,
    )
    assert moved != text
    assert map_disagreements(moved) and moved != generated

    scaled = text.replace(
        "`frequency_setpoint_hz` | uint16 | 0.01 |", "`frequency_setpoint_hz` | uint16 | 0.1 |", 1
    )
    assert scaled != text and map_disagreements(scaled)

    reworded = text.replace("| drive fault |", "| drive failure |", 1)
    assert reworded != text and code_disagreements(reworded)

    dropped = "\n".join(line for line in text.splitlines() if not line.startswith("| 21 |"))
    assert code_disagreements(dropped)

    renamed = text.replace("| 5 | `FAULT` |", "| 5 | `FAILED` |", 1)
    assert renamed != text and code_disagreements(renamed)

"""`crane-gateway io check` over OPC UA against the soft-PLC's server on 127.0.0.1 (port 0).

The lab rig's node map as served reads whole; a broken copy (a node the server does not
have, one mapped with another data type) names each bad node with the server's answer,
where the link would refuse the whole connection at the first.
"""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import pytest
import tomlkit

from gateway import cli
from gateway.profiles import load_profile
from sim_plant.process_image import ProcessImage
from tests.image_support import inputs
from tests.sim_support import LOOPBACK_CONTROL, endpoint_port, opcua_server

pytestmark = [pytest.mark.protocol]

LAB = Path(__file__).resolve().parent.parent / "plc_profiles" / "lab-rig-opcua.toml"


def _copy(directory: Path, text: str, name: str) -> Path:
    """``text`` at the loopback tests' timing: the server answers from this test's own
    process, beside the check's thread, so a 20 ms answer here is that contention, and the
    lab rig's 15 ms request timeout would make the timing verdict, not the tags, fail it."""
    document = tomlkit.parse(text)
    control = document.setdefault("control", tomlkit.table())
    for field in LOOPBACK_CONTROL.model_fields_set:
        control[field] = getattr(LOOPBACK_CONTROL, field)  # type: ignore[index]
    path = directory / name
    path.write_text(tomlkit.dumps(document), encoding="utf-8")
    return path


async def test_the_node_map_reads_and_a_broken_copy_names_each_bad_node(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    opcua = load_profile(LAB).plc.opcua
    assert opcua is not None
    image = ProcessImage()
    image.inputs = inputs(estop_ok=True, rope_length_m=0.75)
    text = LAB.read_text(encoding="utf-8")
    broken = text.replace('node = "Crane.Hoist.RopeLength"', 'node = "Crane.Hoist.Rope"')
    broken = re.sub(r'(node = "Crane.EStopOk", +type = )"Boolean"', r'\1"Double"', broken, count=1)
    assert (
        broken.count('Crane.Hoist.Rope"') == 1
        and 'Crane.EStopOk",          type = "Double"' in broken
    )
    async with opcua_server(image, opcua) as served:
        port = endpoint_port(served.map.endpoint)
        print(f"soft-PLC OPC UA server on 127.0.0.1:{port}")
        good = ["io", "check", "--profile", str(_copy(tmp_path, text, "lab.toml"))]
        status = await asyncio.to_thread(cli.main, [*good, "--port", str(port)])
        out = capsys.readouterr().out
        bad = ["io", "check", "--profile", str(_copy(tmp_path, broken, "broken.toml"))]
        failed = await asyncio.to_thread(cli.main, [*bad, "--port", str(port)])
        broken_out = capsys.readouterr().out
    print(out, broken_out)
    assert status == 0, out
    rope = next(line for line in out.splitlines() if line.startswith("rope_length_m "))
    assert rope.split()[-4:] == ["0.75", "0.75", "m", "ok"]
    assert "the map costs 2 requests a cycle" in out
    assert failed == 2
    ns = "nsu=urn:crane-gateway:softplc"
    assert f"rope_length_m: node {ns};s=Crane.Hoist.Rope: BadNodeIdUnknown" in broken_out
    assert f"estop_ok: node {ns};s=Crane.EStopOk: data type Boolean, mapped Double" in broken_out

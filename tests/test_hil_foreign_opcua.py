"""Hardware-in-the-loop over OPC UA on a PLC's own node set: numeric, GUID and opaque
NodeIds in namespaces the map names by URI.

``crane-sim`` serves ``tests/profiles/lab-rig-foreign-opcua.toml``'s map exactly as written
(the soft-PLC's own maps use string NodeIds only) in its own process; the gateway's link
resolves the namespace indexes at connect, checks every node's data type there, and runs
a shaped press-cruise-release against it over loopback. The same node kinds against a
plain asyncua server are in tests/test_opcua_foreign_nodes.py.
"""

from __future__ import annotations

import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from asyncua.sync import Client

from gateway.demo.runner import DemoRig
from gateway.io_view import io_view
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.hil_support import calm_erl_move
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

FOREIGN = Path(__file__).resolve().parent / "profiles" / "lab-rig-foreign-opcua.toml"


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[DemoRig]:
    profile = tmp_path / FOREIGN.name
    shutil.copy(FOREIGN, profile)
    with DemoRig("opcua", tmp_path, profile=profile) as rig:
        print(f"crane-sim OPC UA on 127.0.0.1:{rig.port}")
        yield rig


def served_kinds(rig: DemoRig) -> set[type]:
    """The identifier types of the nodes the soft-PLC serves in the PLC's namespace and
    the drive vendor's, browsed as any client would."""
    plc = rig.service.profile.plc
    assert plc is not None and plc.opcua is not None
    with Client(plc.opcua.endpoint) as client:
        indexes = {
            client.get_namespace_index(u) for u in ("urn:example:line-plc", "urn:example:drives")
        }
        return {
            type(child.nodeid.Identifier)
            for child in client.nodes.objects.get_children()
            if child.nodeid.NamespaceIndex in indexes
        }


@rerun_after_host_stalls
def test_a_foreign_node_set_runs_a_calm_shaped_move_over_opcua(
    rig: DemoRig, pytestconfig: pytest.Config
) -> None:
    assert {int, uuid.UUID, bytes} <= served_kinds(rig)
    rows, why = calm_erl_move(rig, settle_s=6.0)
    worst = max(r.residual_dmp_deg for r in rows)
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row("i18 item 1: soft-PLC serving numeric, GUID and opaque NodeIds, shaped move",
            "OPC UA", "residual within the calm bound (0.01 deg quiet)",
            f"worst {worst:.4f} deg", None, None, None, True)
    )  # fmt: skip
    # The gateway's view of the node set (GET /api/v1/io's rows) is live over OPC UA too.
    service = rig.service
    values, changes, now = service.io_values()
    tags = {
        (r.direction, r.signal): r
        for r in io_view(service.io_tags, values, changes, now, service.snapshot()).tags
    }
    assert {r.quality for r in tags.values()} == {"good"}, tags
    assert tags["input", "drive_ready"].address.startswith("nsu=urn:example:drives;g=")
    assert tags["input", "drive_ready"].value is True
    assert isinstance(tags["output", "state"].raw, int)
    print("\n".join(f"{r.kind}: residual {r.residual_dmp_deg:.5f} deg ({why})" for r in rows))

"""The PLC's inputs and outputs as the cycle last read and wrote them, in every cycle record.

``GET /api/v1/io`` shows every mapped input and output live without a second connection
to the PLC: the link keeps the signal values it decodes and encodes anyway
(``PlcLink.last_read``, ``last_written``); the cycle process copies one number per tag
into the cycle's record (``RecordLayout``'s I/O area, in ``io_tags`` order: a bit as 0 or
1, NaN where nothing was read or written yet and for an implausible reading); the API
process tracks when each changed (``RecordFeed``) and builds the rows
(``gateway.io_view``). So the cycle's cost is one float per tag packed with the rest of
its record: no per-tag objects, no second request.
"""

from __future__ import annotations

import math

from gateway.plc.link import PlcLink
from gateway.plc.tag_list import Tag, tag_list
from gateway.profiles import Profile

IO_DIRECTIONS = ("input", "output")  # the map's sensors are the soft-PLC's evaluation signals


def io_tags(profile: Profile) -> list[Tag]:
    """The tags of the profile's PLC map that the cycle reads or writes, in record order."""
    if profile.plc is None:
        return []
    return [tag for tag in tag_list(profile.plc.link_map) if tag.direction in IO_DIRECTIONS]


class IoSource:
    """Where each tag's value is in the link's last read and write (cycle process)."""

    def __init__(self, tags: list[Tag]) -> None:
        self._keys = tuple((tag.direction == "output", tag.signal) for tag in tags)

    def values(self, link: PlcLink) -> list[float]:
        """One float per tag (a constant's is NaN: the tag itself carries it)."""
        read, written = link.last_read, link.last_written
        return [float((written if out else read).get(name, math.nan)) for out, name in self._keys]

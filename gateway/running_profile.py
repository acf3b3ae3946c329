"""What a running gateway takes from a changed profile at once, and what waits for a restart.

The PLC link and the control cycle are built once, when the service starts: the map and
transport, the cycle period, the request timeout, the reconnect backoff and the link-loss
limits stay as they were until the process restarts. Everything else (crane, payloads,
tables, shaping, inverter scaling, heartbeat timeout, hoist limits) is taken at a cycle
boundary at rest; a change during a move is refused before it gets this far.

So the gateway runs a profile of its own: the saved one, with the restart-only settings it
started with. That combination is validated like any profile before a change is saved, so
the cycle never runs values that contradict each other (a new heartbeat timeout shorter
than the old cycle that still runs), and the answer to a change names, field by field,
which of the two applies. It is the combination that is planned and sent to the cycle. A
change of live fields only costs one validation (the combination is then the saved profile
itself); a change of a restart-only field costs two, one for each of two different
profiles: the one saved for the next start, and the one that runs until then.
"""

from __future__ import annotations

from typing import Any, Literal

from gateway.profiles import Profile, ProfileError, parse_profile

Applies = Literal["live", "after restart"]
RESTART_ONLY: tuple[str, ...] = (
    "plc",
    "control.cycle_s",
    "control.request_timeout_s",
    "control.link_loss_s",
    "control.reconnect_min_s",
    "control.reconnect_max_s",
)


class RestartFirst(ProfileError):
    """A valid profile whose live part contradicts the restart-only settings still running."""


def applies(field: str) -> Applies:
    """When a change of the dotted profile ``field`` takes effect."""
    restart = any(field == name or field.startswith(f"{name}.") for name in RESTART_ONLY)
    return "after restart" if restart else "live"


def changed_fields(old: Profile, new: Profile) -> list[str]:
    """Dotted paths of the values that differ (a list, such as a table's grid, is one)."""
    return _differences(old.model_dump(mode="json"), new.model_dump(mode="json"), "")


def _differences(old: Any, new: Any, prefix: str) -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        keys = [*old, *(key for key in new if key not in old)]
        return [
            field
            for key in keys
            for field in _differences(old.get(key), new.get(key), f"{prefix}{key}.")
        ]
    return [] if old == new else [prefix.removesuffix(".")]


def restart_fields(started: Profile, saved: Profile) -> list[str]:
    """The saved changes that the running gateway does not run yet."""
    return [f for f in changed_fields(started, saved) if applies(f) == "after restart"]


def running_profile(started: Profile, saved: Profile) -> Profile:
    """``saved`` with the restart-only settings of ``started``, validated as a whole.

    Raises RestartFirst naming the field when the saved profile's live values do not go
    with what still runs; the saved profile itself is valid (the caller checked that), so
    when no restart-only setting differs it is what runs, and is not validated again.
    """
    if not restart_fields(started, saved):
        return saved
    data = saved.model_dump()
    data["plc"] = started.plc.model_dump() if started.plc is not None else None
    for name in RESTART_ONLY:
        section, _, key = name.partition(".")
        if key:
            data[section][key] = getattr(getattr(started, section), key)
    try:
        return parse_profile(data, "running")
    except ProfileError as error:
        running = started.model_dump(mode="json")
        kept = ", ".join(
            f"{field} = {_value_at(running, field)}" for field in restart_fields(started, saved)
        )
        raise RestartFirst(
            f"{str(error).removeprefix('running: ')}; until a restart the gateway keeps "
            f"{kept}: restart first, then change this",
            error.errors,
        ) from None


def _value_at(data: Any, field: str) -> Any:
    for part in field.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data

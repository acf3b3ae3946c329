"""The state directory: where a gateway writes, so that its profile can stay read-only.

A profile installed by a package, baked into an image or mounted read-only is the crane as
commissioned; what the REST API changes afterwards (tables solved, shaping tuned) is the
crane as it runs. With a state directory (``--state-dir``, ``CRANE_GATEWAY_STATE_DIR``, or
systemd's ``StateDirectory=``) the gateway works on ``STATE_DIR/profile.toml``:

- seeded from the profile at the first start (validated first, so a bad profile leaves no
  copy), then loaded and saved there on every later start;
- the profile itself seeds it at that first start only: a new profile is taken by removing
  the working copy. The log says which file runs and where it came from, and at every
  later start a WARNING names the keys in which the copy and the profile differ, so that
  an edit of the profile that is not running is never silent (``crane-gateway config
  diff`` shows the values);
- the audit log goes beside it (``crane-gateway-audit.jsonl``) unless one is named.

Without a state directory the gateway saves into the profile itself, as it always did; if
that file or its folder is not writable it says so at start, and REST changes are refused
with the reason (500, nothing changed).
"""

from __future__ import annotations

import logging
import os
import tomllib
from pathlib import Path
from typing import Any

from gateway.profile_diff import KeyChange, diff
from gateway.profiles import atomic_write_text, load_profile

WORKING_PROFILE = "profile.toml"

log = logging.getLogger(__name__)


def writable(profile: Path) -> bool:
    """Whether saving can replace ``profile`` (a temporary file in its folder, then rename)."""
    return os.access(profile, os.W_OK) and os.access(profile.parent, os.W_OK | os.X_OK)


def working_profile(profile: Path, state_dir: Path | None) -> Path:
    """The profile file the gateway loads and saves; seeds the state directory's copy.

    Raises ProfileError (the seed is invalid) or OSError (the folder cannot be made).
    """
    if state_dir is None:
        if profile.exists() and not writable(profile):  # a missing one: its load says so
            log.warning(
                "profile %s is read-only and no state directory is set: REST changes will "
                "be refused (give --state-dir to keep a working copy there)",
                profile,
            )
        return profile
    state_dir.mkdir(mode=0o750, parents=True, exist_ok=True)
    working = state_dir / WORKING_PROFILE
    if working.exists():
        _say_what_runs(profile, working)
        return working
    load_profile(profile)  # refuse a bad seed before anything is written
    atomic_write_text(working, profile.read_text(encoding="utf-8"))
    log.info("working profile %s, seeded from %s", working, profile)
    return working


def _parsed(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def working_changes(profile: Path, working: Path) -> list[KeyChange]:
    """The keys in which ``working`` (the state directory's copy) differs from ``profile``.

    Raises OSError or tomllib.TOMLDecodeError when either cannot be read as TOML.
    """
    return diff(_parsed(profile), _parsed(working))


def _say_what_runs(profile: Path, working: Path) -> None:
    try:
        changes = working_changes(profile, working)
    except (OSError, tomllib.TOMLDecodeError) as error:
        log.warning(
            "working profile %s (the state directory's copy); %s cannot be compared: %s",
            working,
            profile,
            error,
        )
        return
    if not changes:
        log.info(
            "working profile %s (the state directory's copy, the same as %s)", working, profile
        )
        return
    keys = [change.key for change in changes]
    log.warning(
        "working profile %s (the state directory's copy) runs; it differs from %s in %d "
        "key(s): %s (crane-gateway config diff --profile %s --state-dir %s shows them; "
        "remove the copy to run the profile)",
        working,
        profile,
        len(keys),
        ", ".join(keys),
        profile,
        working.parent,
    )

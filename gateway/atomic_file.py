"""Replace a file so that readers see the old or the new one, never half, in two steps.

``stage_text`` writes the new text into a temporary file beside the target and syncs it:
every failure a write can meet on a healthy machine (a full disk, a quota, a folder that
is not writable, an I/O error on fsync) happens there, while the target is untouched.
``StagedText.commit`` then renames it over the target, the one step that makes the new text
the file's, and ``discard`` removes it instead. A profile change uses the gap between the
two: the control cycle is asked to take the change after it is staged and before it is
committed, so a change the cycle refuses is never written, and one it takes fails to save
only if the rename itself fails.
"""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)


class StagedText:
    """New text for ``target``, written and synced beside it, not yet in its place."""

    def __init__(self, target: Path, temporary: Path) -> None:
        self.target = target
        self._temporary = temporary

    def commit(self) -> None:
        """Rename it over the target; OSError (the target as it was) if the OS refuses.

        Once renamed, the target is the new text: a failure to sync its folder afterwards
        is logged, not raised (the change is made; only whether a power loss now could
        bring the old file back is in doubt).
        """
        try:
            os.replace(self._temporary, self.target)
        except BaseException:
            self.discard()
            raise
        try:
            dir_fd = os.open(self.target.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as error:
            log.warning("%s replaced, but its folder could not be synced: %s", self.target, error)

    def discard(self) -> None:
        """Remove the staged text; the target stays as it was."""
        self._temporary.unlink(missing_ok=True)


def stage_text(path: str | os.PathLike[str], text: str) -> StagedText:
    """``text`` staged to replace ``path`` (see the module docstring).

    The new file takes the mode and, where this process may set it, the owner and group of
    the file it replaces: mkstemp creates 0600, and a file that other accounts read (an
    editor, a container's user) must not turn private on its first save. A new file keeps
    mkstemp's 0600.
    """
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        _take_mode_and_owner(fd, target)
        with os.fdopen(fd, "w", encoding="utf-8") as tmp:
            tmp.write(text)
            tmp.flush()
            os.fsync(tmp.fileno())
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return StagedText(target, Path(tmp_name))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Replace ``path`` with ``text`` at once: staged, then committed."""
    stage_text(path, text).commit()


def _take_mode_and_owner(fd: int, target: Path) -> None:
    try:
        old = target.stat()
    except FileNotFoundError:
        return
    # Another user's file becomes ours, as any editor would leave it. Before chmod: chown
    # may clear set-id bits.
    with contextlib.suppress(PermissionError):
        os.fchown(fd, old.st_uid, old.st_gid)
    os.fchmod(fd, stat.S_IMODE(old.st_mode))

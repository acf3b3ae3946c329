"""Profile changes from the API: one at a time, off the event loop, errors as HTTP answers.

``GatewayService.update_profile`` reads the profile file, validates and plans the change
(once each), has the control cycle take it and only then replaces the file, all under the
service's one lock: two concurrent read-modify-write cycles on one file would lose one of
them, and the API is not the only caller (the demo changes the method directly). It runs
in a worker thread so the event loop (the telemetry streams, the other requests) never
waits on the disk, the lock or the cycle's answer.

The request's audit intent (``gateway.audit``) was written before this is called; the
worker thread fsyncs the audit file before the profile is read, so the intent of a change
is on the disk before the change's commit point (the rename), whatever stops the process
or the machine between the two.

A change that is valid but cannot run with what runs now (a table stale for the crane,
live values that contradict the link and timing kept until a restart) is a conflict
(409); an invalid one is a 422 naming the field inside the request body where it can.
"""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, status
from starlette.concurrency import run_in_threadpool

from gateway.api.errors import profile_invalid
from gateway.audit import AuditLog
from gateway.control.cycle_host import CycleUnavailable
from gateway.planning.freshness import StaleTable
from gateway.profiles import EditMode, ProfileError
from gateway.running_profile import RestartFirst
from gateway.service import GatewayService, MoveInProgress, ProfileChange


class ProfileWriter:
    def __init__(self, service: GatewayService, audit: AuditLog) -> None:
        self._service = service
        self._audit = audit

    def _save(self, tables: dict[str, Any], how: EditMode) -> ProfileChange:
        self._audit.sync()
        return self._service.update_profile(tables, how)

    async def update(self, tables: dict[str, Any], how: EditMode = "replace") -> ProfileChange:
        """Apply profile tables (``how``: ``gateway.profiles.edit_profile_file``): 409 while
        moving, if a table would be left stale or if the change must wait for a restart
        first; 422 if invalid; 500 if not saved; 503 while no control cycle process runs."""
        service = self._service
        try:
            return await run_in_threadpool(self._save, tables, how)
        except MoveInProgress as error:
            raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
        except CycleUnavailable as error:  # restarting: the file is as it was
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(error)) from None
        except (StaleTable, RestartFirst) as error:  # valid, but cannot run now
            message = str(error).removeprefix(f"{service.profile_path}: ")
            raise HTTPException(status.HTTP_409_CONFLICT, message) from None
        except ValueError as error:  # ProfileError: one line naming the field
            message = str(error).removeprefix(f"{service.profile_path}: ")
            errors = error.errors if isinstance(error, ProfileError) else []
            location = next(iter(tables)) if len(tables) == 1 else None
            raise profile_invalid(errors, location, message) from None
        except OSError as error:
            raise HTTPException(
                status.HTTP_500_INTERNAL_SERVER_ERROR,
                f"profile not saved, the running configuration is unchanged: {error}",
            ) from None

"""The cranes ``run`` serves: the site file's ``[cranes]``, or the one of ``--profile``.

Each is loaded, validated and planned here, before any process starts, so a bad profile,
a stale table or a PLC link this host cannot open stops ``run`` naming the crane (exit 2,
or 4 for the link), and nothing of the site has started. Each crane's working profile is
its own: the site's state directory holds one folder per crane (``STATE/NAME``), and the
one audit log of the site lies in the state directory, else beside the site file. A site
of two or more cranes has one transition planner for all of them (``planner_service``:
one worker, not one per cycle), which ``run`` starts before the cranes and stops after.

The cranes' cycles are dealt over the cores and staggered over their period
(``gateway.control.cycle_placement`` says why).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from gateway.audit import DEFAULT_NAME as AUDIT_NAME
from gateway.control.cycle_placement import allowed_cpus, cycle_placements
from gateway.control.planner_service import PlannerService
from gateway.exit_codes import RuntimeFailure
from gateway.plc.link_preflight import link_problems
from gateway.profiles import ProfileError
from gateway.service import GatewayService
from gateway.settings import GatewaySettings, env_of
from gateway.site import SiteConfig
from gateway.state_dir import working_profile


@dataclass(frozen=True)
class SiteCranes:
    services: dict[str, GatewayService]  # by the crane's name on the site, in its order
    audit_file: Path
    from_site: bool  # the site file named them (else: the one crane of --profile)
    planner: PlannerService | None = None  # the cranes' shared planner (several cranes)

    @property
    def several(self) -> bool:
        return len(self.services) > 1


def site_cranes(settings: GatewaySettings, site: SiteConfig) -> SiteCranes:
    if site.cranes and settings.profile is not None:
        raise ValueError(
            f"the site file {settings.site} names its cranes ([cranes]): give no --profile "
            f"(nor {env_of('profile')})"
        )
    if not site.cranes:
        if settings.profile is None:
            raise ValueError(
                f"no profile: give --profile FILE or set {env_of('profile')}, or a site file "
                "with [cranes]"
            )
        service = GatewayService(working_profile(settings.profile, settings.state_dir))
        audit = settings.audit_log or service.profile_path.with_name(AUDIT_NAME)
        _check_link(service, "")
        return SiteCranes({service.profile.name: service}, audit, from_site=False)
    services: dict[str, GatewayService] = {}
    planner = PlannerService() if len(site.cranes) > 1 else None
    placements = cycle_placements(len(site.cranes), allowed_cpus())
    for (name, crane), realtime in zip(site.cranes.items(), placements, strict=True):
        state_dir = crane.state_dir or (settings.state_dir / name if settings.state_dir else None)
        try:
            working = working_profile(crane.profile, state_dir)
            services[name] = GatewayService(working, None, realtime, planner=planner)
        except ProfileError as error:
            raise ProfileError(f"crane {name}: {error}", error.errors) from None
        _check_link(services[name], f"crane {name}: ")
    assert settings.site is not None  # cranes come only from a site file
    folder = settings.state_dir or settings.site.resolve().parent
    audit = settings.audit_log or folder / AUDIT_NAME
    return SiteCranes(services, audit, from_site=True, planner=planner)


def _check_link(service: GatewayService, who: str) -> None:
    plc = service.profile.plc
    if plc is None:
        name = service.profile.name
        raise ValueError(f"{who}profile '{name}' has no [plc] table: nothing to run")
    problems = link_problems(plc, os.environ)
    if problems:
        raise RuntimeFailure(f"{who}the PLC link cannot work on this host: {'; '.join(problems)}")

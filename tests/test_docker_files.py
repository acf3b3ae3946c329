"""docker/: what the Dockerfile and compose.yaml name exists in the CLIs, the API and the repo.

No Docker engine runs where these tests run, so nothing is built or started. Instead the
files are parsed (the Dockerfile by a small line parser, compose.yaml by PyYAML) and every
command line they hold goes through the real argparse parsers of ``crane-gateway`` and
``crane-sim`` (parsed, never executed); the health checks' URLs are requested, in process,
from the real FastAPI apps; the profile the containers use is loaded and validated; ports,
volumes, the user and the token's origin are checked against each other.
"""

from __future__ import annotations

import glob
import json
import re
import shlex
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import httpx
import pytest
import yaml
from fastapi import FastAPI
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from gateway.cli import build_parser as gateway_parser
from gateway.cli_commands import run_command
from gateway.profiles import load_profile
from gateway.settings import STOP_API_AUTO, GatewaySettings
from sim_plant.cli import build_parser as sim_parser

REPO = Path(__file__).resolve().parents[1]
DOCKER = REPO / "docker"
DOCKERFILE = DOCKER / "Dockerfile"
COMPOSE = DOCKER / "compose.yaml"
ENV_EXAMPLE = DOCKER / ".env.example"
CONSTRAINTS = DOCKER / "constraints.txt"
LAB_RIG_MODBUS = REPO / "plc_profiles" / "lab-rig-modbus.toml"
LOOPBACK = "127.0.0.1"
LOCAL_URL = re.compile(r"http://(?:127\.0\.0\.1|localhost):(\d+)(/[^'\"\s]*)")


# -- a Dockerfile line parser ----------------------------------------------------------------


@dataclass(frozen=True)
class Instruction:
    keyword: str
    args: str

    def exec_form(self) -> list[str]:
        value = json.loads(self.args)
        assert isinstance(value, list) and all(isinstance(v, str) for v in value), self
        return value


def parse_dockerfile(text: str) -> tuple[dict[str, str], list[list[Instruction]]]:
    """(ARGs before the first FROM, stages); each stage starts with its FROM."""
    logical: list[str] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue  # comments and blank lines, also inside a continued instruction
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        logical.append(pending + line)
        pending = ""
    assert not pending, "the Dockerfile ends inside a continued line"
    global_args: dict[str, str] = {}
    stages: list[list[Instruction]] = []
    for line in logical:
        keyword, _, args = line.partition(" ")
        instruction = Instruction(keyword.upper(), args.strip())
        if instruction.keyword == "FROM":
            stages.append([instruction])
        elif stages:
            stages[-1].append(instruction)
        else:
            assert instruction.keyword == "ARG", f"{instruction.keyword} before FROM"
            name, _, default = instruction.args.partition("=")
            global_args[name] = default
    return global_args, stages


@dataclass(frozen=True)
class Image:
    """What the final stage of docker/Dockerfile declares."""

    base_images: list[str]
    stage: list[Instruction]

    def all(self, keyword: str) -> list[Instruction]:
        return [i for i in self.stage if i.keyword == keyword]

    def last(self, keyword: str) -> Instruction | None:
        found = self.all(keyword)
        return found[-1] if found else None

    def cmd(self) -> list[str]:
        """The command a container runs when compose names none: ENTRYPOINT + CMD."""
        entrypoint, cmd = self.last("ENTRYPOINT"), self.last("CMD")
        return (entrypoint.exec_form() if entrypoint else []) + (cmd.exec_form() if cmd else [])

    def volumes(self) -> list[str]:
        paths: list[str] = []
        for volume in self.all("VOLUME"):
            args = volume.args
            paths += json.loads(args) if args.startswith("[") else args.split()
        return paths

    def exposed_ports(self) -> set[int]:
        return {int(p.split("/")[0]) for e in self.all("EXPOSE") for p in e.args.split()}

    def healthcheck(self) -> tuple[list[str], list[str]]:
        """(options, command) of the last HEALTHCHECK."""
        found = self.last("HEALTHCHECK")
        assert found is not None, "the image has no HEALTHCHECK"
        options, _, command = found.args.partition("CMD ")
        assert command, f"HEALTHCHECK without CMD: {found.args}"
        text = command.strip()
        argv = json.loads(text) if text.startswith("[") else ["/bin/sh", "-c", text]
        return options.split(), argv

    def copies(self) -> list[tuple[list[str], list[str], str]]:
        """(flags, sources, destination) of each COPY from the build context."""
        result = []
        for copy in self.all("COPY"):
            words = shlex.split(copy.args)
            flags = [w for w in words if w.startswith("--")]
            paths = [w for w in words if not w.startswith("--")]
            if not any(f.startswith("--from=") for f in flags):
                result.append((flags, paths[:-1], paths[-1]))
        return result

    def repo_file(self, container_path: str) -> Path:
        """The file of the repository that a COPY put at ``container_path``."""
        for _flags, sources, dest in reversed(self.copies()):
            if dest.endswith("/") and container_path.startswith(dest):
                for source in sources:
                    candidate = REPO / source / container_path.removeprefix(dest)
                    if candidate.is_file():
                        return candidate
            elif container_path == dest and len(sources) == 1:
                return REPO / sources[0]
        raise AssertionError(f"no COPY of the repository puts a file at {container_path}")


def load_image() -> Image:
    global_args, stages = parse_dockerfile(DOCKERFILE.read_text(encoding="utf-8"))
    bases = []
    for stage in stages:
        base = stage[0].args.split()[0]
        for name, value in global_args.items():
            base = base.replace(f"${{{name}}}", value).replace(f"${name}", value)
        bases.append(base)
    return Image(base_images=bases, stage=stages[-1])


# -- compose.yaml --------------------------------------------------------------------------


def load_compose() -> dict[str, Any]:
    document = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))  # resolves << merge keys
    assert isinstance(document, dict)
    return document


def service(name: str) -> dict[str, Any]:
    services = load_compose()["services"]
    assert name in services, f"compose.yaml has no service '{name}'"
    return services[name]


def command_of(name: str, image: Image) -> list[str]:
    """A service's argv: its compose ``command`` (list form only), else the image's."""
    command = service(name).get("command")
    if command is None:
        return image.cmd()
    assert isinstance(command, list), f"{name}: write 'command' as a list, no shell splitting"
    entrypoint = service(name).get("entrypoint")
    assert entrypoint is None, f"{name}: the image's ENTRYPOINT is kept; do not override it"
    prefix = image.last("ENTRYPOINT")
    return (prefix.exec_form() if prefix else []) + [str(word) for word in command]


def healthcheck_argv(name: str, image: Image) -> list[str]:
    check = service(name).get("healthcheck")
    if check is None:
        return image.healthcheck()[1]
    test = check["test"]
    assert isinstance(test, list) and test[0] == "CMD", f"{name}: healthcheck test as CMD list"
    return [str(word) for word in test[1:]]


def local_url(argv: list[str]) -> tuple[int, str]:
    """(port, path) of the loopback URL a health check fetches."""
    found = LOCAL_URL.search(" ".join(argv))
    assert found, f"no http://127.0.0.1:PORT/... URL in {argv}"
    return int(found.group(1)), found.group(2)


def published(name: str) -> list[tuple[str | None, int]]:
    """(host IP, container port) of each published port of a service."""
    result: list[tuple[str | None, int]] = []
    for port in service(name).get("ports", []):
        if isinstance(port, dict):
            result.append((port.get("host_ip"), int(port["target"])))
            continue
        text = str(port).split("/")[0]
        if text.startswith("["):  # [v6]:HOST:CONTAINER
            ip, _, rest = text[1:].partition("]:")
            result.append((ip, int(rest.split(":")[-1])))
            continue
        parts = text.split(":")
        result.append((parts[0] if len(parts) == 3 else None, int(parts[-1])))
    return result


def console_scripts() -> dict[str, str]:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    return pyproject["project"]["scripts"]


def client(app: FastAPI) -> httpx.AsyncClient:
    """A client on the app itself, no socket: the request goes through its real routes."""
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://container")


def git(*args: str) -> subprocess.CompletedProcess[str]:
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)


# -- the Dockerfile ---------------------------------------------------------------------------


def test_base_image_is_a_pinned_slim_python_3_11() -> None:
    image = load_image()
    assert len(set(image.base_images)) == 1, f"build and runtime differ: {image.base_images}"
    base = image.base_images[0]
    assert re.fullmatch(r"python:3\.11\.\d+-slim-[a-z]+@sha256:[0-9a-f]{64}", base), base


def test_the_container_runs_as_a_created_non_root_user() -> None:
    image = load_image()
    user = image.last("USER")
    assert user is not None, "no USER: the container would run as root"
    name, _, group = user.args.partition(":")
    assert name not in ("root", "0") and group not in ("root", "0"), user.args
    runs = " ".join(i.args for i in image.all("RUN"))
    assert re.search(rf"useradd\b.*(--uid {name}\b|\b{name}$)", runs, re.M), (
        f"USER {name} is not created by a RUN useradd"
    )


def test_the_image_runs_crane_gateway_on_the_exposed_port_with_a_token() -> None:
    image = load_image()
    argv = image.cmd()
    assert argv[0] == "crane-gateway" and console_scripts()["crane-gateway"] == "gateway.cli:main"
    args = gateway_parser().parse_args(argv[1:])
    assert args.command == "run" and args.handler is run_command.run_gateway
    host, port = run_command.parse_listen(args.api)
    assert host == "0.0.0.0", "inside a container the API must listen on all interfaces"
    assert image.exposed_ports() == {port}
    # A listener off loopback is refused without a token; it must come from the environment
    # (compose's env file), never from the image or the command line.
    assert not run_command.is_loopback(host)
    assert args.token_file is None
    for env in image.all("ENV") + image.all("ARG"):
        assert run_command.TOKEN_ENV not in env.args, "the token must not be in the image"


async def test_the_healthcheck_gets_a_route_of_the_gateway_api(tmp_path: Path) -> None:
    from gateway.api.app import create_app
    from gateway.api.models import Health
    from gateway.service import GatewayService  # builds the service, starts nothing

    image = load_image()
    options, argv = image.healthcheck()
    assert argv[0] == "python", "slim has no curl: the check uses the image's own Python"
    assert any(option.startswith("--start-period=") for option in options)
    port, path = local_url(argv)
    args = gateway_parser().parse_args(image.cmd()[1:])
    # The stop door's health: a flood of the API's port cannot fail the check.
    door = GatewaySettings(api=args.api, stop_api=args.stop_api or STOP_API_AUTO).stop_listen
    assert door is not None and run_command.is_loopback(door[0]) and port == door[1]
    # Liveness, never readiness: /ready is 503 while a fault is latched, and restarting an
    # "unhealthy" container would clear that fault without the operator's reset.
    assert path == "/api/v1/health"
    assert "gateway" in load_compose()["services"]
    assert local_url(healthcheck_argv("gateway", image))[1] == "/api/v1/health"
    app = create_app(GatewayService(image.repo_file(args.profile)), None, tmp_path)
    # The service is not started: the route answers 503 "down" (a missing one would be 404).
    async with client(app) as http:
        response = await http.get(path)
        readiness = await http.get("/api/v1/ready")
    assert response.status_code == 503 and response.json()["status"] == "down"
    assert readiness.status_code == 503 and not readiness.json()["ready"]
    answer = app.openapi()["paths"][path]["get"]["responses"]["200"]
    schema = answer["content"]["application/json"]["schema"]["$ref"]
    assert schema == f"#/components/schemas/{Health.__name__}", "the liveness route"


def test_the_profile_folder_is_a_volume_the_user_owns() -> None:
    image = load_image()
    args = gateway_parser().parse_args(image.cmd()[1:])
    folder = str(PurePosixPath(args.profile).parent)
    assert folder in image.volumes(), "the gateway saves into the profile's folder"
    assert (args.profiles_dir or folder) == folder
    seeded = [flags for flags, _, dest in image.copies() if dest.rstrip("/") == folder]
    assert seeded, f"nothing seeds {folder}"
    assert all(any(f.startswith("--chown=") and "root" not in f for f in fl) for fl in seeded)
    runs = " ".join(i.args for i in image.all("RUN"))
    assert re.search(rf"install -d -o \S+ -g \S+ .*{re.escape(folder)}\b", runs), (
        f"{folder} itself must belong to the user: saving creates a temporary file there"
    )
    mounts = [str(v).split(":") for v in service("gateway").get("volumes", [])]
    sources = [m[0] for m in mounts if len(m) > 1 and m[1] == folder]
    assert len(sources) == 1, f"gateway: mount one volume at {folder}, not {mounts}"
    assert sources[0] in (load_compose().get("volumes") or {}), "mount a named volume there"


# -- the profile both containers use -------------------------------------------------------


def test_the_gateway_profile_validates_and_points_at_the_sim_service() -> None:
    image = load_image()
    args = gateway_parser().parse_args(image.cmd()[1:])
    profile = load_profile(image.repo_file(args.profile))
    assert profile.plc is not None and profile.plc.transport == "modbus"
    assert profile.plc.modbus is not None
    sim_args = sim_parser().parse_args(command_of("sim", image)[1:])
    assert profile.plc.modbus.host == "sim" and "sim" in load_compose()["services"]
    assert profile.plc.modbus.port == sim_args.modbus[1]


def test_the_docker_profile_is_the_lab_rig_profile_but_for_the_host() -> None:
    """docker/profiles/ must follow plc_profiles/lab-rig-modbus.toml: copy changes over."""
    image = load_image()
    args = gateway_parser().parse_args(image.cmd()[1:])
    docker = tomllib.loads(image.repo_file(args.profile).read_text(encoding="utf-8"))
    lab = tomllib.loads(LAB_RIG_MODBUS.read_text(encoding="utf-8"))
    for data in (docker, lab):
        del data["name"]
        data.pop("description", None)
        del data["plc"]["modbus"]["host"]
    assert docker == lab, f"{image.repo_file(args.profile)} has drifted from {LAB_RIG_MODBUS}"


# -- compose.yaml ------------------------------------------------------------------------------


def test_both_services_are_built_from_this_dockerfile_as_one_image() -> None:
    gateway, sim = service("gateway"), service("sim")
    for spec in (gateway, sim):
        build = spec["build"]
        assert (COMPOSE.parent / build["context"]).resolve() == REPO
        assert (REPO / build["dockerfile"]).resolve() == DOCKERFILE
    assert gateway["image"] == sim["image"]


def test_the_sim_command_parses_and_listens_for_the_compose_network() -> None:
    from gateway.plc.maps import ModbusMap
    from sim_plant.config import sim_config_from_profile

    image = load_image()
    argv = command_of("sim", image)
    assert argv[0] == "crane-sim" and console_scripts()["crane-sim"] == "sim_plant.cli:main"
    args = sim_parser().parse_args(argv[1:])
    assert args.modbus is not None and args.modbus[0] == "0.0.0.0"
    assert args.api is not None and args.api[0] == "0.0.0.0"
    assert args.opcua is None and args.scenario is None and args.record is None
    profile_file = image.repo_file(str(args.profile))
    profile = load_profile(profile_file)
    sim_config_from_profile(profile, str(profile_file))
    assert profile.plc is not None and isinstance(profile.plc.modbus, ModbusMap)
    # The sim reads the image's read-only copy, not the gateway's volume.
    assert str(PurePosixPath(args.profile).parent) not in image.volumes()


async def test_the_sim_healthcheck_gets_a_route_of_its_operator_api() -> None:
    from sim_plant.operator_api import create_app
    from sim_plant.softplc import SoftPlc

    image = load_image()
    args = sim_parser().parse_args(command_of("sim", image)[1:])
    port, path = local_url(healthcheck_argv("sim", image))
    assert port == args.api[1]
    profile = load_profile(image.repo_file(str(args.profile)))
    async with client(create_app(SoftPlc(profile.crane))) as http:
        response = await http.get(path)
    assert response.status_code == 200 and response.json()["time_s"] == 0


def test_ports_are_published_on_loopback_only_and_reach_the_apis() -> None:
    image = load_image()
    services = load_compose()["services"]
    for name, spec in services.items():
        assert spec.get("network_mode") is None, f"{name}: stay on the compose network"
        for ip, _port in published(name):
            assert ip == LOOPBACK, f"{name}: publish on {LOOPBACK} only, not {ip or 'all'}"
    gateway_api = run_command.parse_listen(gateway_parser().parse_args(image.cmd()[1:]).api)
    sim_api = sim_parser().parse_args(command_of("sim", image)[1:]).api
    assert [port for _, port in published("gateway")] == [gateway_api[1]]
    assert [port for _, port in published("sim")] == [sim_api[1]]


def test_the_token_comes_from_the_uncommitted_env_file() -> None:
    gateway = service("gateway")
    env_file = gateway.get("env_file")
    files = env_file if isinstance(env_file, list) else [env_file]
    paths = [f["path"] if isinstance(f, dict) else f for f in files]
    assert (COMPOSE.parent / paths[0]).resolve() == DOCKER / ".env", paths
    token_names = (run_command.TOKEN_ENV, run_command.TOKEN_FILE_ENV)
    for name, spec in load_compose()["services"].items():
        environment = spec.get("environment") or {}
        text = json.dumps(environment)
        assert not any(t in text for t in token_names), f"{name}: token literal in compose"
    example = dict(
        line.split("=", 1)
        for line in ENV_EXAMPLE.read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    )
    assert example == {run_command.TOKEN_ENV: ""}, "the template holds no usable token"
    assert git("check-ignore", "-q", "docker/.env").returncode == 0, "docker/.env not ignored"
    assert git("ls-files", "docker/.env").stdout == "", "docker/.env is committed"


def test_the_gateway_waits_for_a_healthy_sim_and_restarts() -> None:
    gateway, sim = service("gateway"), service("sim")
    assert gateway["depends_on"]["sim"]["condition"] == "service_healthy"
    assert sim.get("healthcheck"), "service_healthy needs the sim's own health check"
    assert gateway.get("restart") in ("always", "unless-stopped", "on-failure")


# -- the build context and the pinned dependencies ------------------------------------------


def test_dockerignore_keeps_local_and_secret_files_out_of_the_context() -> None:
    lines = {
        line.strip().rstrip("/")
        for line in (REPO / ".dockerignore").read_text(encoding="utf-8").splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".git", ".venv", "artifacts", ".env", "**/.env", "*.token"} <= lines
    for _flags, sources, _dest in load_image().copies():
        for source in sources:
            assert source.rstrip("/") not in lines, f"COPY {source} is excluded from the context"
            assert (REPO / source).exists(), f"COPY {source}: not in the repository"


def top_level_packages() -> list[str]:
    """The folders that [tool.setuptools.packages.find] takes (``gateway*`` -> gateway)."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    patterns = tool["setuptools"]["packages"]["find"]["include"]
    return sorted(
        {
            p.split(".")[0].rstrip("*")
            for p in patterns
            if (REPO / p.split(".")[0].rstrip("*")).is_dir()
        }
    )


def test_the_build_stage_copies_every_package_the_wheel_holds() -> None:
    """The image's ``pip install .`` builds from what the build stage copied: a package that
    pyproject includes but the Dockerfile leaves out (plc_profiles, which the demo reads)
    would be missing from the image without any error."""
    _args, stages = parse_dockerfile(DOCKERFILE.read_text(encoding="utf-8"))
    copied = {
        source.rstrip("/")
        for stage in stages[:-1]
        for copy in stage
        if copy.keyword == "COPY" and not copy.args.startswith("--from")
        for source in shlex.split(copy.args)[:-1]
    }
    packages = top_level_packages()
    assert {"gateway", "sim_plant", "plc_profiles"} <= set(packages), packages
    missing = [p for p in packages if p not in copied]
    assert not missing, f"the build stage does not COPY {missing} before pip install ."


def test_the_build_stage_copies_the_files_the_metadata_names() -> None:
    """``pip install .`` reads ``readme`` and every ``license-files`` entry: a file that
    pyproject names and the build stage does not copy fails the image's build."""
    _args, stages = parse_dockerfile(DOCKERFILE.read_text(encoding="utf-8"))
    copied = {
        source.rstrip("/")
        for stage in stages[:-1]
        for copy in stage
        if copy.keyword == "COPY" and not copy.args.startswith("--from")
        for source in shlex.split(copy.args)[:-1]
    }
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    named = [project["readme"], *project.get("license-files", [])]
    assert "LICENSE" in named, named
    missing = [name for name in named if name not in copied or not (REPO / name).is_file()]
    assert not missing, f"the build stage does not COPY {missing} before pip install ."


def test_pip_install_dot_ships_the_packages_data_files() -> None:
    """The image installs with ``pip install .`` (not editable): a file inside a package
    (gateway/, sim_plant/, plc_profiles/) that is not Python (the dashboard's static files,
    the bundled profiles) reaches the image only through [tool.setuptools.package-data].
    Globs are matched as setuptools does, relative to the package that holds the file."""
    if (REPO / "MANIFEST.in").exists():
        pytest.skip("MANIFEST.in decides; this test reads package-data only")
    tracked = git("ls-files", "-z", *top_level_packages()).stdout.split("\0")
    data = [REPO / f for f in tracked if f and not f.endswith(".py") and (REPO / f).is_file()]
    tool = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    package_data: dict[str, list[str]] = tool.get("setuptools", {}).get("package-data", {})
    missing = []
    for file in data:
        shipped = False
        for folder in file.parents:
            if folder == REPO:
                break
            if not (folder / "__init__.py").exists():
                continue
            package = ".".join(folder.relative_to(REPO).parts)
            patterns = [*package_data.get(package, []), *package_data.get("*", [])]
            patterns += package_data.get("", [])
            relative = file.relative_to(folder).as_posix()
            for pattern in patterns:
                found = glob.glob(pattern, root_dir=folder, recursive=True)
                if relative in {Path(f).as_posix() for f in found}:
                    shipped = True
        if not shipped:
            missing.append(file.relative_to(REPO).as_posix())
    assert not missing, f"not in the wheel (add to [tool.setuptools.package-data]): {missing}"


def test_constraints_pin_every_runtime_dependency_within_its_range() -> None:
    pins: dict[str, str] = {}
    for line in CONSTRAINTS.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and version.strip(), f"not pinned exactly: {line}"
            pins[canonicalize_name(name)] = version.strip()
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    for text in pyproject["project"]["dependencies"] + pyproject["build-system"]["requires"]:
        requirement = Requirement(text)
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{requirement.name} is not pinned in {CONSTRAINTS.name}"
        assert requirement.specifier.contains(pins[name]), f"{name}=={pins[name]} vs {text}"

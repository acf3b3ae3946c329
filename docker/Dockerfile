# crane-gateway and crane-sim in one image. Build from the repository root:
#   docker build -f docker/Dockerfile -t crane-gateway:local .
# (docker/compose.yaml does this). Checked by tests/test_docker_files.py; see docker/README.md
# for what has and has not been run.

# Python 3.11 on Debian 12 (bookworm, glibc 2.36), the same Debian and Python minor version
# the project is developed and tested on; pinned by tag and by the digest of its
# multi-platform index (amd64 and arm64).
ARG PYTHON_IMAGE=python:3.11.14-slim-bookworm@sha256:65a93d69fa75478d554f4ad27c85c1e69fa184956261b4301ebaf6dbb0a3543d

# ---- build: a virtual environment with the project and its pinned dependencies ----------
FROM ${PYTHON_IMAGE} AS build

ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1

RUN python -m venv /opt/venv
WORKDIR /src

# Dependencies first (their layer is reused while only the code changes). Wheels only: every
# pinned package has one for CPython 3.11 on x86_64 and aarch64, so no compiler is needed.
# The one exception, paho-mqtt 1.6.1 (pysparkplug's dependency; the gateway's MQTT client is
# gmqtt), is published as a pure-Python sdist only: built from it, still without a compiler.
COPY docker/constraints.txt docker/constraints.txt
RUN /opt/venv/bin/pip install --only-binary=:all: --no-binary=paho-mqtt -r docker/constraints.txt

# The project itself, from the repository's own files (a regular, non-editable install),
# built by the pinned setuptools installed above; the build tools then leave the venv.
# plc_profiles/ is a package of its own: the bundled profiles `crane-gateway demo` reads.
COPY pyproject.toml README.md LICENSE NOTICE ./
COPY gateway/ gateway/
COPY sim_plant/ sim_plant/
COPY plc_profiles/ plc_profiles/
RUN /opt/venv/bin/pip install --only-binary=:all: --constraint docker/constraints.txt \
        --no-build-isolation . \
    && /opt/venv/bin/pip uninstall --yes setuptools wheel \
    && /opt/venv/bin/pip check \
    && /opt/venv/bin/crane-gateway --help > /dev/null \
    && /opt/venv/bin/crane-sim --help > /dev/null \
    && cd / && /opt/venv/bin/python -c "from gateway.demo.runner import bundled_profile as b; \
        b('lab-rig-modbus.toml'); b('lab-rig-opcua.toml')"

# ---- runtime ---------------------------------------------------------------------------
FROM ${PYTHON_IMAGE}

# numba writes its compiled-kernel cache here (site-packages belongs to root); matplotlib
# its font cache under HOME.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/home/crane \
    NUMBA_CACHE_DIR=/home/crane/.cache/numba

RUN groupadd --system --gid 10001 crane \
    && useradd --system --uid 10001 --gid crane --home-dir /home/crane --create-home \
        --shell /usr/sbin/nologin crane \
    && install -d -o crane -g crane -m 0750 /profiles

COPY --from=build /opt/venv /opt/venv

# Read-only reference copy (crane-sim reads its plant from here), and the gateway's own
# copy in /profiles: the gateway saves accepted changes there (temporary file + rename in the
# same folder), so the folder is a volume owned by the gateway's user. A new named volume
# starts with this file; an existing one keeps the saved configuration across upgrades.
COPY docker/profiles/ /opt/crane-gateway/profiles/
COPY --chown=crane:crane docker/profiles/ /profiles/
VOLUME ["/profiles"]

USER 10001:10001
WORKDIR /home/crane

EXPOSE 8080

# Liveness, not readiness: GET /api/v1/health answers 200 while the control cycle runs and
# 503 once it has stopped for good, when restarting the container is the remedy. Not
# /api/v1/ready: it is 503 while the PLC link is down or a fault is latched, and an
# orchestrator that restarts an unhealthy container would then clear a latched fault (an
# e-stop, a drive fault) without the operator's reset, and restart-loop the gateway while
# the PLC is merely switched off. Asked on the stop door (--stop-api, loopback inside the
# container), a listener with an event loop of its own: a flood of the API's port cannot
# slow it, so a flood cannot make the container "unhealthy" and restart it (which would
# clear a latched fault too). slim has no curl: Python's urllib it is.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8081/api/v1/health', timeout=4).status == 200 else 1)"]

# The API token comes from the environment (CRANE_GATEWAY_TOKEN, or a file named by
# CRANE_GATEWAY_TOKEN_FILE): without one, crane-gateway refuses to listen on 0.0.0.0.
CMD ["crane-gateway", "run", "--profile", "/profiles/lab-rig-docker.toml", "--api", "0.0.0.0:8080", "--stop-api", "127.0.0.1:8081"]

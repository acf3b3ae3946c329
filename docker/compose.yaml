# The gateway and the soft-PLC simulator on one compose network. From the repository root:
#   cp docker/.env.example docker/.env   # then put a token in it
#   docker compose -f docker/compose.yaml up --build
# Published on 127.0.0.1 only: the gateway's dashboard/API on 8080, the simulator's operator
# API on 8081. Modbus TCP (sim:5020) stays inside the compose network.
# Checked by tests/test_docker_files.py; never started here (see docker/README.md).
name: crane-gateway

x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: crane-gateway:local
  init: true

services:
  sim:
    <<: *image
    # The plant from the image's read-only profile; listeners on 0.0.0.0 so that the gateway
    # container can reach them as host "sim".
    command:
      - crane-sim
      - --profile
      - /opt/crane-gateway/profiles/lab-rig-docker.toml
      - --modbus
      - 0.0.0.0:5020
      - --api
      - 0.0.0.0:8081
    ports:
      - "127.0.0.1:8081:8081"
    healthcheck:
      # The image's check probes the gateway's port; the simulator's operator API serves its
      # state instead.
      test:
        - CMD
        - python
        - -c
        - "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8081/api/v1/state', timeout=4).status == 200 else 1)"
      interval: 10s
      timeout: 5s
      start_period: 20s
      retries: 3

  gateway:
    <<: *image
    # Command from the image: crane-gateway run --profile /profiles/lab-rig-docker.toml
    # --api 0.0.0.0:8080 --stop-api 127.0.0.1:8081 (the profile's PLC is host "sim", port
    # 5020; the stop door on the container's own loopback, for its health check).
    env_file: .env # CRANE_GATEWAY_TOKEN; git-ignored, template in .env.example
    volumes:
      - profiles:/profiles
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      sim:
        condition: service_healthy
    restart: unless-stopped

volumes:
  profiles:

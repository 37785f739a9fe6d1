# A gfbench run in containers: one router, the bench, the nav and the recorder, all from
# one image (Dockerfile). `docker compose up --build`; the MCAP lands in ./logs/.
# Set the run with GFBENCH_RUN_ID, GFBENCH_PROFILE, GFBENCH_SEED (shell or .env file).
# The MAVLink bridge starts only when asked: `docker compose --profile hil up`, relaying to
# GFBENCH_UDP (HOST:PORT, default the docker host's port 14550, a ground station's).
x-gfbench: &gfbench
  image: gfbench:latest
  pull_policy: never              # built locally by the router service, never pulled
  depends_on: [router]
  environment: &client-env
    GFBENCH_CONNECT: tcp/router:7447
    GFBENCH_RUN_ID: ${GFBENCH_RUN_ID:-compose}

services:
  router:
    image: gfbench:latest
    build:
      context: .
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    command: ["router"]
    environment:
      GFBENCH_LISTEN: tcp/0.0.0.0:7447    # inside the compose network only (not published)

  nav:
    <<: *gfbench
    command: ["nav"]

  recorder:
    <<: *gfbench
    command: ["record"]
    environment:
      <<: *client-env
      GFBENCH_OUT: /app/logs/     # <run id>-<UTC time>.mcap in it: a new log each run
    volumes:
      - ./logs:/app/logs

  bench:
    <<: *gfbench
    command: ["bench"]
    environment:
      <<: *client-env
      GFBENCH_PROFILE: ${GFBENCH_PROFILE:-c172x-takeoff-pattern}
      GFBENCH_SEED: ${GFBENCH_SEED:-1}

  bridge:
    <<: *gfbench
    profiles: [hil]                 # not part of a plain `docker compose up`
    command: ["mavlink-bridge", "--udp", "${GFBENCH_UDP:-host.docker.internal:14550}"]
    extra_hosts:
      - host.docker.internal:host-gateway   # the docker host by name, on Linux too

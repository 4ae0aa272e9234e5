# The paper's platoon, grown to five robots, as containers: a zenoh router and one container
# per process, all clients of the router; robots 4 and 5 share one container, a robot host
# (`platoon robot-host --ids 4-5`: two robots in one process, each with its own keys). The coordinator attaches (starts nothing) and waits for the others.
# Run, from the repository (docs/compose.md):
#   docker compose up --build --abort-on-container-exit --exit-code-from coordinator
# `up` starts every service (the coordinator depends on all of them), and exits with the
# coordinator's status when the run is over. The recording lands in
# ./runs/compose/paper-platoon.mcap. The router is published on 127.0.0.1:7448, not 7447
# (where a local `platoon run` listens), so both can run at once and host-side tools can
# join:  platoon replay ... --connect tcp/127.0.0.1:7448
# Secured always: `secure-init` writes a security set (one credential per process, the
# router's passwords and access-control list) into the `secure` volume once; the router
# admits only those credentials and lets each process publish and read only what its role
# needs (docs/runtime.md, "Security"). A host-side tool needs a credential of the set too,
# e.g. the read-only one: docker compose cp secure-init:/secure/observer.json .
x-platoon: &platoon
  build: .
  image: platoon-sim:latest
  init: true  # a real PID 1 that forwards SIGTERM and reaps
  depends_on:
    router:
      condition: service_started  # no health gate: every client retries its router for 60 s
  environment: &platoon-env
    PLATOON_ZENOH_CONNECT: tcp/router:7448
    PLATOON_ZENOH_MODE: client
    PLATOON_NAMESPACE: platoon
    PLATOON_SECURE: /secure
  volumes: ["secure:/secure:ro"]

services:
  secure-init:
    <<: *platoon
    depends_on: []
    # keeps an existing set (every container must use the same one); --force makes a new one
    command: ["platoon", "secure", "init", "/secure", "--robots", "5", "--host", "4-5"]
    volumes: ["secure:/secure"]

  router:
    # pinned to the zenoh version of the eclipse-zenoh Python package (pyproject.toml)
    image: eclipse/zenoh:1.10.2
    command: ["--config", "/secure/router.json5", "--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7448"]
    depends_on:
      secure-init:
        condition: service_completed_successfully
    volumes: ["secure:/secure:ro"]
    ports: ["127.0.0.1:7448:7448"]

  coordinator:
    <<: *platoon
    command: ["platoon", "run", "paper-platoon", "--attach", "--quiet", "--set", "robots.count=5"]
    depends_on:  # so that `docker compose up` starts the whole topology, whatever is named
      secure-init:
        condition: service_completed_successfully
      router:
        condition: service_started
      world:
        condition: service_started
      recorder:
        condition: service_started
      robot1:
        condition: service_started
      robot2:
        condition: service_started
      robot3:
        condition: service_started
      robots4-5:
        condition: service_started

  world:
    <<: *platoon
    command: ["platoon", "world"]

  recorder:
    <<: *platoon
    command: ["platoon", "record", "--out", "/data/paper-platoon.mcap", "--overwrite"]  # a restart (or the next `up`) replaces it
    volumes: ["./runs/compose:/data", "secure:/secure:ro"]
    stop_grace_period: 20s  # on an abort it still writes the summary and indexes

  robot1:
    <<: *platoon
    command: ["platoon", "robot", "--id", "1"]

  robot2:
    <<: *platoon
    command: ["platoon", "robot", "--id", "2"]

  robot3:
    <<: *platoon
    command: ["platoon", "robot", "--id", "3"]

  robots4-5:  # a robot host: one process, one session and one credential (host-4-5) for both
    <<: *platoon
    command: ["platoon", "robot-host", "--ids", "4-5"]

volumes:
  secure:

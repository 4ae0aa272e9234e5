# The paper's platoon as containers: a zenoh router and one container per process, all
# clients of the router. The coordinator attaches (starts nothing) and waits for the others.
# Run:  docker compose up --abort-on-container-exit coordinator
# The recording lands in ./runs/compose/paper-platoon.mcap.
x-platoon: &platoon
  build: .
  image: platoon-sim:latest
  depends_on: [router]
  environment: &platoon-env
    PLATOON_ZENOH_CONNECT: tcp/router:7447
    PLATOON_ZENOH_MODE: client
    PLATOON_NAMESPACE: platoon

services:
  router:
    # pinned to the zenoh version of the eclipse-zenoh Python package (pyproject.toml)
    image: eclipse/zenoh:1.10.2
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  coordinator:
    <<: *platoon
    command: ["platoon", "run", "paper-platoon", "--attach", "--quiet"]

  world:
    <<: *platoon
    command: ["platoon", "world"]

  recorder:
    <<: *platoon
    command: ["platoon", "record", "--out", "/data/paper-platoon.mcap"]
    volumes: ["./runs/compose:/data"]

  robot1:
    <<: *platoon
    command: ["platoon", "robot", "--id", "1"]

  robot2:
    <<: *platoon
    command: ["platoon", "robot", "--id", "2"]

  robot3:
    <<: *platoon
    command: ["platoon", "robot", "--id", "3"]

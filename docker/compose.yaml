# One Zenoh router, one planner service, one bridge running a merge episode.
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit bridge
# Bridge and planner are Zenoh clients of the router (the multi-machine topology: put them on
# any hosts that reach router:7447). The episode result lands in ./runs/.
services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    command: ["--no-multicast-scouting"]
    ports:
      - "7447:7447"

  planner:
    build:
      context: ..
      dockerfile: docker/planner.Dockerfile
    image: p2dbm-planner
    depends_on: [router]
    command: ["serve", "--planner", "p2dbm_route", "--name", "p2dbm_route", "--connect", "tcp/router:7447"]
    stop_grace_period: 5s

  bridge:
    build:
      context: ..
      dockerfile: docker/bridge.Dockerfile
    image: p2dbm-bridge
    depends_on: [router, planner]
    command: ["run", "--scenario", "onramp_short", "--seed", "0", "--planner", "p2dbm_route",
              "--connect", "tcp/router:7447", "--no-spawn", "--discover-s", "60",
              "--out", "/runs/onramp_short-s0", "--record", "/runs/onramp_short-s0/run.mcap"]
    volumes:
      - ../runs:/runs

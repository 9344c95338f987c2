# A swarm as services: the router, the tap (swarm run --external), the sim, 4 agents.
# From the repository root:
#   docker compose -f deploy/docker-compose.yml up --build --abort-on-container-exit tap
# The results are in deploy/runs/circle/summary.json. Across machines: run the router where
# every host reaches it and point the others' --connect at that host (see README,
# "Across hosts"). The same commands are tested across network namespaces in
# tests/integration/test_multihost.py.
x-swarm: &swarm
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: swarm:latest
  depends_on: [router]
  restart: "no"

services:
  router:
    <<: *swarm
    depends_on: []
    command: ["swarm", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  tap:
    <<: *swarm
    command: ["swarm", "run", "circle", "--external", "--connect", "tcp/router:7447",
              "--swarm-id", "compose", "--out", "/runs/circle"]
    volumes: ["./runs:/runs"]

  sim:
    <<: *swarm
    depends_on: [router, tap]
    command: ["python", "-m", "sim", "--scenario", "circle", "--connect", "tcp/router:7447",
              "--swarm-id", "compose"]

  agent0: &agent
    <<: *swarm
    command: ["python", "-m", "agents", "--id", "0", "--scenario", "circle",
              "--connect", "tcp/router:7447", "--swarm-id", "compose"]
  agent1:
    <<: *agent
    command: ["python", "-m", "agents", "--id", "1", "--scenario", "circle",
              "--connect", "tcp/router:7447", "--swarm-id", "compose"]
  agent2:
    <<: *agent
    command: ["python", "-m", "agents", "--id", "2", "--scenario", "circle",
              "--connect", "tcp/router:7447", "--swarm-id", "compose"]
  agent3:
    <<: *agent
    command: ["python", "-m", "agents", "--id", "3", "--scenario", "circle",
              "--connect", "tcp/router:7447", "--swarm-id", "compose"]

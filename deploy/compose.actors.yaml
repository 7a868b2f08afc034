# Machine B of the two-machine set-up in deploy/compose.yaml: actors 1-3, each a TLS client
# (its own certificate, CN actor-N, and password) of the router on machine A.
#   ADFQ_ROUTER=tls/<machine A address>:7447 docker compose -f deploy/compose.actors.yaml up
# The address must be one given to `certs make --router-host` (the actors verify the
# router's certificate against it). Nothing here listens or publishes a port.
name: adfq-train-actors

x-actor: &actor
  image: adfq-train:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  volumes:
    - runs:/runs
    - ${ADFQ_SECRETS:-./secrets}:/secrets:ro
  restart: on-failure

services:
  actor-1:
    <<: *actor
    command: ["adfq-train", "actor", "--run-dir", "/runs/main", "--actor-id", "1",
              "--secrets", "/secrets", "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "${ADFQ_ROUTER:?set ADFQ_ROUTER=tls/<machine A>:7447}"]

  actor-2:
    <<: *actor
    command: ["adfq-train", "actor", "--run-dir", "/runs/main", "--actor-id", "2",
              "--secrets", "/secrets", "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "${ADFQ_ROUTER:?set ADFQ_ROUTER=tls/<machine A>:7447}"]

  actor-3:
    <<: *actor
    command: ["adfq-train", "actor", "--run-dir", "/runs/main", "--actor-id", "3",
              "--secrets", "/secrets", "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "${ADFQ_ROUTER:?set ADFQ_ROUTER=tls/<machine A>:7447}"]

volumes:
  runs: {}

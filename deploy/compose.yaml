# One run across containers, with mutual TLS, passwords and the run's access rules on.
# Machine A runs this file: a Python Zenoh router, replay, learner, evaluator and one actor,
# each running the same `adfq-train <role>` command a person types. Machine B runs
# deploy/compose.actors.yaml (more actors) against machine A's router.
#
#   adfq-train certs make --out deploy/secrets --actors 4 --router-host <machine A address>
#   copy deploy/secrets to machine B too (it needs only ca.pem and the actor-N files)
#   docker compose -f deploy/compose.yaml up
#
# The router listens with TLS only (tls/...); clients without a certificate signed by the
# CA, or with a wrong password, cannot connect. Its port is published for machine B: never
# publish it without TLS. Every service reads the run config from the shared run folder
# (/runs/main/config.toml); put your own config there first, or let the first service write
# the defaults. `name` and `actor.num_actors` must match on both machines (the router
# generates the access rules from them).
name: adfq-train

x-service: &service
  image: adfq-train:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  volumes:
    - runs:/runs
    - ${ADFQ_SECRETS:-./secrets}:/secrets:ro
  restart: on-failure
  depends_on:
    - router

services:
  router:
    image: adfq-train:latest
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    volumes:
      - ${ADFQ_SECRETS:-./secrets}:/secrets:ro
    command: ["adfq-train", "router", "--secrets", "/secrets",
              "--set", "actor.num_actors=4", "--listen", "tls/0.0.0.0:7447"]
    ports:
      - "7447:7447"

  replay:
    <<: *service
    command: ["adfq-train", "replay", "--run-dir", "/runs/main", "--secrets", "/secrets",
              "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "tls/router:7447"]

  learner:
    <<: *service
    command: ["adfq-train", "learner", "--run-dir", "/runs/main", "--secrets", "/secrets",
              "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "tls/router:7447"]

  evaluator:
    <<: *service
    command: ["adfq-train", "evaluator", "--run-dir", "/runs/main", "--secrets", "/secrets",
              "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "tls/router:7447"]

  actor:
    <<: *service
    command: ["adfq-train", "actor", "--run-dir", "/runs/main", "--actor-id", "0",
              "--secrets", "/secrets", "--set", "actor.num_actors=4",
              "--mode", "client", "--connect", "tls/router:7447"]

volumes:
  runs: {}

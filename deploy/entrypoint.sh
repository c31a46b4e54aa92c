#!/bin/sh
# Entry point of the fusionrl image: `ROLE [OPTIONS...]` runs `fusion ROLE OPTIONS...`.
#
#   actor        gets a unique --id (actor-<container hostname>) and --index (a seed) unless
#                given, so that `docker compose up --scale actor=40` needs no per-replica setup.
#   healthcheck  ROLE [ID]: a cheap liveliness probe for compose (imports zenoh and pydantic,
#                not torch), exit 0 when ROLE (or ROLE/ID) holds a liveliness token.
#   anything else is handed to `fusion` unchanged (replay, learner, monitor, certs, ...).
#
# No credential is baked into the image: the roles read FUSION_ZENOH__USER/PASSWORD from the
# environment that docker-compose.yml passes in.
set -eu

role="${1:-}"
case "$role" in
  actor)
    shift
    case " $* " in
      *" --id "* | *" --id="*) ;;
      *) set -- --id "actor-$(hostname)" "$@" ;;
    esac
    case " $* " in
      *" --index "* | *" --index="*) ;;
      # Distinct seeds per replica (Sec. V: actors explore independently).
      *) set -- --index "$(( $(hostname | cksum | cut -d ' ' -f 1) % 100000 ))" "$@" ;;
    esac
    exec fusion actor "$@"
    ;;
  healthcheck)
    shift
    exec python -c 'import sys; from app.deploy_cli import probe_main; sys.exit(probe_main(sys.argv[1:]))' "$@"
    ;;
  "")
    exec fusion --help
    ;;
  *)
    exec fusion "$@"
    ;;
esac

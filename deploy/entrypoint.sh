#!/bin/sh
# Entry point of the fusionrl image: `ROLE [OPTIONS...]` runs `fusion ROLE OPTIONS...`.
#
#   actor        gets a unique --id (actor-<container hostname>) and --index (a seed) unless
#                given, so that `docker compose up --scale actor=40` needs no per-replica setup.
#   router       the secured router (`fusion deploy router --certs DIR ...`, with --robot when
#                FUSIONRL_POLICY_PASSWORD or its _FILE is set). Started as root
#                (compose does), it copies the certificate files into its tmpfs, owned by the
#                unprivileged user, and drops to that user: `fusion certs` writes the key with
#                mode 0600 for the host user who ran it, and a bind mount keeps that owner.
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
  router)
    shift
    certs="${FUSION_CERTS:-/certs}"
    for f in ca.pem router.pem router-key.pem; do
      if [ ! -r "$certs/$f" ]; then
        echo "error: $certs/$f missing or unreadable: run \`fusion certs deploy/certs\` on the host" >&2
        exit 2
      fi
    done
    # The robot side's users too, once their passwords are given (docker-compose.yml passes
    # them empty otherwise); `fusion deploy router --robot` then needs all five.
    if [ -n "${FUSIONRL_POLICY_PASSWORD:-}" ] || [ -n "${FUSIONRL_POLICY_PASSWORD_FILE:-}" ]; then
      set -- --robot "$@"
    fi
    if [ "$(id -u)" = 0 ]; then
      private="${FUSION_PRIVATE_DIR:-/run/fusion}/certs"
      mkdir -p "$private"
      cp "$certs/ca.pem" "$certs/router.pem" "$certs/router-key.pem" "$private/"
      chown -R 10001:10001 "$private"
      chmod 0700 "$private"
      exec setpriv --reuid=10001 --regid=10001 --clear-groups \
        fusion deploy router --certs "$private" "$@"
    fi
    exec fusion deploy router --certs "$certs" "$@"
    ;;
  healthcheck)
    shift
    exec python -c 'import sys; from fusionrl.app.deploy_cli import healthcheck_main; sys.exit(healthcheck_main(sys.argv[1:]))' "$@"
    ;;
  "")
    exec fusion --help
    ;;
  *)
    exec fusion "$@"
    ;;
esac

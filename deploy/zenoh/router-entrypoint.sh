#!/bin/sh
# Starts the official zenohd (eclipse/zenoh image, Alpine) with the secured configuration.
# The user/password dictionary is written here, from the environment, into a tmpfs: it is
# never part of the image, the repository or a volume. A missing password stops the router
# before it listens, naming the variable (no default passwords).
set -eu
umask 077

missing=""
for role in ACTOR LEARNER REPLAY MONITOR SUPERVISOR OPERATOR; do
  eval "value=\${FUSIONRL_${role}_PASSWORD:-}"
  if [ -z "$value" ]; then
    missing="$missing FUSIONRL_${role}_PASSWORD"
  fi
  case "$value" in
    *:* | *" "*) echo "error: FUSIONRL_${role}_PASSWORD must not contain ':' or blanks" >&2; exit 2 ;;
  esac
done
if [ -n "$missing" ]; then
  echo "error: missing credential:$missing (fusion deploy secrets writes them to .env)" >&2
  exit 2
fi

certs="${FUSION_CERTS:-/certs}"
for f in ca.pem router.pem router-key.pem; do
  if [ ! -r "$certs/$f" ]; then
    echo "error: $certs/$f missing or unreadable: run \`fusion certs deploy/certs\` on the host" >&2
    exit 2
  fi
done

dict="${FUSION_USRPWD_FILE:-/run/fusion/usrpwd.txt}"
mkdir -p "$(dirname "$dict")"
{
  echo "actor:${FUSIONRL_ACTOR_PASSWORD}"
  echo "learner:${FUSIONRL_LEARNER_PASSWORD}"
  echo "replay:${FUSIONRL_REPLAY_PASSWORD}"
  echo "monitor:${FUSIONRL_MONITOR_PASSWORD}"
  echo "supervisor:${FUSIONRL_SUPERVISOR_PASSWORD}"
  echo "operator:${FUSIONRL_OPERATOR_PASSWORD}"
} > "$dict"
unset FUSIONRL_ACTOR_PASSWORD FUSIONRL_LEARNER_PASSWORD FUSIONRL_REPLAY_PASSWORD \
  FUSIONRL_MONITOR_PASSWORD FUSIONRL_SUPERVISOR_PASSWORD FUSIONRL_OPERATOR_PASSWORD

exec "${ZENOHD:-/zenohd}" -c "${FUSION_ROUTER_CONFIG:-/etc/fusion/router-secure.json5}" "$@"

#!/usr/bin/env bash
# Start a local Ray head for `ray job submit`: GCS, dashboard and job API on 127.0.0.1 only,
# token authentication on. Runs in the foreground (`ray start --block`): stop it with Ctrl-C or
# by killing this script's PID. Never `ray stop`: it kills every Ray process on the machine.
#
#   platform/start_ray_head.sh                      # then, in another shell:
#   ray job submit --address http://127.0.0.1:8265 --working-dir . \
#       --runtime-env platform/runtime_env.yaml -- python -m jobs.train --env-steps 20000
#
# Settings (environment): RAY_HEAD_PORT (6379), RAY_DASHBOARD_PORT (8265),
# RAY_CLIENT_SERVER_PORT (10001), RAY_DASHBOARD_AGENT_LISTEN_PORT (52365: the job agent; a second
# Ray on this machine, even a plain ray.init(), holds it: then pick another, or jobs are refused
# with "No available agent"), RAY_NUM_CPUS (2), RAY_AUTH_TOKEN_PATH (~/.ray/auth_token: the
# token clients must hold; made here if missing, with `ray get-auth-token --generate`).
# Run it from the environment the jobs need (the project's virtualenv on PATH): job drivers and
# workers use this head's Python.
set -euo pipefail

export RAY_AUTH_MODE=token
if [[ -n "${RAY_AUTH_TOKEN_PATH:-}" ]]; then
    # `ray get-auth-token --generate` refuses a RAY_AUTH_TOKEN_PATH that does not exist yet:
    # make the token the way Ray does (256 random bits, hex), readable by this user only.
    if [[ ! -s "$RAY_AUTH_TOKEN_PATH" ]]; then
        (umask 077 && python -c 'import secrets; print(secrets.token_hex(32), end="")' >"$RAY_AUTH_TOKEN_PATH")
    fi
elif ! ray get-auth-token >/dev/null 2>&1; then
    ray get-auth-token --generate >/dev/null
fi

exec ray start --head --block \
    --node-ip-address=127.0.0.1 \
    --port="${RAY_HEAD_PORT:-6379}" \
    --ray-client-server-port="${RAY_CLIENT_SERVER_PORT:-10001}" \
    --include-dashboard=true \
    --dashboard-host=127.0.0.1 \
    --dashboard-port="${RAY_DASHBOARD_PORT:-8265}" \
    --dashboard-agent-listen-port="${RAY_DASHBOARD_AGENT_LISTEN_PORT:-52365}" \
    --num-cpus="${RAY_NUM_CPUS:-2}" \
    --disable-usage-stats

#!/usr/bin/env bash
# Start a local Ray head for `ray job submit`: every socket it opens (GCS, raylet, object
# manager, dashboard, job agent, client server, metrics) on 127.0.0.1 only, token authentication
# on. Runs in the foreground (`ray start --block`): stop it with Ctrl-C or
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
# token clients must hold; made here if missing, with `ray get-auth-token --generate`),
# RAY_NODE_IP (127.0.0.1: the address the head advertises and binds to; to take worker nodes from
# other machines, set it to this machine's interface address: then Ray's gRPC servers listen on
# every interface, and the token guards every call; the dashboard stays on 127.0.0.1).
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

node_ip="${RAY_NODE_IP:-127.0.0.1}"
if [[ "$node_ip" == 127.0.0.1 || "$node_ip" == localhost ]]; then
    # Ray 2.61 turns a loopback --node-ip-address into the machine's interface address
    # (ray/_private/services.py: resolve_ip_for_localhost -> get_node_ip_address); then its gRPC
    # servers (GCS, raylet, agents) listen on every interface, the client server and the metrics
    # on that address. Measured with `ss -ltnp`: with a loopback node IP they all listen on
    # 127.0.0.1 (tests/platform/test_job_submit.py lists them). Ray's "cluster mode" off keeps the
    # loopback address: on Linux this variable changes only that, and that `ray start --address`
    # (joining as a worker) refuses in this process, which a head never does.
    export RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0
    node_ip=127.0.0.1
fi

exec ray start --head --block \
    --node-ip-address="$node_ip" \
    --port="${RAY_HEAD_PORT:-6379}" \
    --ray-client-server-port="${RAY_CLIENT_SERVER_PORT:-10001}" \
    --include-dashboard=true \
    --dashboard-host=127.0.0.1 \
    --dashboard-port="${RAY_DASHBOARD_PORT:-8265}" \
    --dashboard-agent-listen-port="${RAY_DASHBOARD_AGENT_LISTEN_PORT:-52365}" \
    --num-cpus="${RAY_NUM_CPUS:-2}" \
    --disable-usage-stats

#!/usr/bin/env bash
# Join this machine to a Ray head as a worker node (token authentication, as the head wants).
# Runs in the foreground (`ray start --block`): stop it with Ctrl-C or by killing this script's
# PID. Never `ray stop`: it kills every Ray process on the machine.
#
#   RAY_HEAD_ADDRESS=10.0.0.5:6379 RAY_AUTH_TOKEN_PATH=~/.ray/auth_token platform/start_ray_worker.sh
#
# Settings (environment): RAY_HEAD_ADDRESS (127.0.0.1:6379: the head's GCS), RAY_NUM_CPUS (2),
# RAY_NODE_IP (127.0.0.1: the address this node advertises; set it on a real network; Ray 2.61
# turns a loopback one into the interface address, and a worker cannot keep it as the head does:
# with "cluster mode" off `ray start --address` refuses; its gRPC servers listen on every interface,
# guarded by the token, platform/README.md),
# RAY_DASHBOARD_AGENT_LISTEN_PORT (52366: a second node on one machine needs its own),
# RAY_AUTH_TOKEN_PATH (~/.ray/auth_token: the head's token, copied here).
set -euo pipefail

export RAY_AUTH_MODE=token
exec ray start --block \
    --address="${RAY_HEAD_ADDRESS:-127.0.0.1:6379}" \
    --node-ip-address="${RAY_NODE_IP:-127.0.0.1}" \
    --dashboard-agent-listen-port="${RAY_DASHBOARD_AGENT_LISTEN_PORT:-52366}" \
    --num-cpus="${RAY_NUM_CPUS:-2}" \
    --disable-usage-stats

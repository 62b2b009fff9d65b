#!/usr/bin/env bash
# Start an MLflow tracking server on 127.0.0.1 with an SQLite backend (or any SQLAlchemy URI,
# e.g. PostgreSQL on a cluster). Runs in the foreground; stop it by its PID.
#
#   platform/start_mlflow_server.sh                # UI and API at http://127.0.0.1:5000
#   export MLFLOW_TRACKING_URI=http://127.0.0.1:5000   # then jobs log there
#
# Settings (environment): MLFLOW_PORT (5000), MLFLOW_BACKEND_STORE_URI (sqlite:///mlflow.db),
# MLFLOW_ARTIFACTS_DESTINATION (./mlartifacts; served through the server, so clients need no
# access to the disk).
set -euo pipefail

exec mlflow server \
    --host 127.0.0.1 \
    --port "${MLFLOW_PORT:-5000}" \
    --backend-store-uri "${MLFLOW_BACKEND_STORE_URI:-sqlite:///mlflow.db}" \
    --artifacts-destination "${MLFLOW_ARTIFACTS_DESTINATION:-./mlartifacts}" \
    --serve-artifacts

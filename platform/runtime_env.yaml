# runtime_env for `ray job submit --runtime-env platform/runtime_env.yaml`.
# The working directory is uploaded minus .gitignore'd files (the virtualenv, runs/, stores) and
# the excludes below. Set MLFLOW_TRACKING_URI to a server (platform/start_mlflow_server.sh) or an
# absolute sqlite path: a relative sqlite:///mlflow.db would land in the job's temporary copy of
# the working directory.
excludes:
  - "tests/"
  - "bench/"
  - "*.gif"
env_vars:
  MLFLOW_TRACKING_URI: "http://127.0.0.1:5000"

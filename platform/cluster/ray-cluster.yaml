# Ray cluster launcher config (`ray up platform/cluster/ray-cluster.yaml`): the project's image on
# every node, token auth on, the MLflow server reached through MLFLOW_TRACKING_URI.
# Fill in the provider for your cloud (this file uses on-prem machines you already have).
# Then:  ray job submit --address http://127.0.0.1:8265 --working-dir . \
#            --runtime-env platform/runtime_env.yaml -- python -m jobs.train --env-steps 200000
#        (with `ray dashboard platform/cluster/ray-cluster.yaml` forwarding 8265 to your machine)
cluster_name: stlmarl
max_workers: 4
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: stlmarl:latest  # built from the repository's Dockerfile, pushed to your registry
  container_name: stlmarl
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --env RAY_AUTH_MODE=token
    - --env RAY_AUTH_TOKEN_PATH=/home/ray/.ray/auth_token
    - --env MLFLOW_TRACKING_URI=http://mlflow.internal:5000

provider:
  type: local
  head_ip: 10.0.0.10
  worker_ips: [10.0.0.11, 10.0.0.12, 10.0.0.13, 10.0.0.14]

auth:
  ssh_user: ubuntu

# One token for the whole cluster: make it once (`ray get-auth-token --generate`) and ship it.
file_mounts:
  /home/ray/.ray/auth_token: ~/.ray/auth_token

head_start_ray_commands:
  - >-
    ray start --head --port=6379 --dashboard-host=127.0.0.1 --dashboard-port=8265
    --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats

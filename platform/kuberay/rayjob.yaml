# KubeRay RayJob: one training run on a fresh Ray cluster in Kubernetes, torn down afterwards.
#   kubectl apply -f platform/kuberay/mlflow.yaml     # once: MLflow + PostgreSQL
#   kubectl create secret generic ray-auth-token --from-literal=token="$(ray get-auth-token --generate)"
#   kubectl apply -f platform/kuberay/rayjob.yaml
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: stlmarl-train-traffic-jam
spec:
  entrypoint: python -m jobs.train --scenario traffic_jam --method stl_guided --seed 0 --env-steps 200000 --env-runners 8
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    env_vars:
      MLFLOW_TRACKING_URI: http://mlflow:5000
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "127.0.0.1"
        num-cpus: "0"  # the head schedules; workers sample
      template:
        spec:
          securityContext: {runAsUser: 1000, runAsNonRoot: true}
          containers:
            - name: ray-head
              image: stlmarl:latest
              env: &auth
                - name: RAY_AUTH_MODE
                  value: token
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: ray-auth-token, key: token}}
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
    workerGroupSpecs:
      - groupName: samplers
        replicas: 2
        minReplicas: 1
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            securityContext: {runAsUser: 1000, runAsNonRoot: true}
            containers:
              - name: ray-worker
                image: stlmarl:latest
                env: *auth
                resources:
                  requests: {cpu: "4", memory: 8Gi}
                  limits: {cpu: "4", memory: 8Gi}

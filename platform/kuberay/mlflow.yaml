# MLflow tracking server with a PostgreSQL backend, for jobs in the cluster (MLFLOW_TRACKING_URI
# http://mlflow:5000). Artifacts are served by the server from its volume.
#   kubectl create secret generic mlflow-postgres --from-literal=password=<choose one>
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mlflow-postgres
spec:
  serviceName: mlflow-postgres
  replicas: 1
  selector: {matchLabels: {app: mlflow-postgres}}
  template:
    metadata: {labels: {app: mlflow-postgres}}
    spec:
      containers:
        - name: postgres
          image: postgres:16
          env:
            - {name: POSTGRES_DB, value: mlflow}
            - {name: POSTGRES_USER, value: mlflow}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: mlflow-postgres, key: password}}
          ports: [{containerPort: 5432}]
          volumeMounts: [{name: data, mountPath: /var/lib/postgresql/data}]
  volumeClaimTemplates:
    - metadata: {name: data}
      spec: {accessModes: [ReadWriteOnce], resources: {requests: {storage: 10Gi}}}
---
apiVersion: v1
kind: Service
metadata: {name: mlflow-postgres}
spec:
  selector: {app: mlflow-postgres}
  ports: [{port: 5432}]
---
apiVersion: apps/v1
kind: Deployment
metadata: {name: mlflow}
spec:
  replicas: 1
  selector: {matchLabels: {app: mlflow}}
  template:
    metadata: {labels: {app: mlflow}}
    spec:
      containers:
        - name: mlflow
          image: stlmarl:latest  # has mlflow; add psycopg2-binary for PostgreSQL
          command: ["bash", "-c"]
          args:
            - >-
              pip install --user psycopg2-binary &&
              mlflow server --host 0.0.0.0 --port 5000
              --backend-store-uri postgresql://mlflow:$(POSTGRES_PASSWORD)@mlflow-postgres:5432/mlflow
              --artifacts-destination /mlartifacts --serve-artifacts
          env:
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: mlflow-postgres, key: password}}
          ports: [{containerPort: 5000}]
          volumeMounts: [{name: artifacts, mountPath: /mlartifacts}]
      volumes:
        - name: artifacts
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata: {name: mlflow}
spec:
  selector: {app: mlflow}
  ports: [{port: 5000}]

# A long-lived Ray cluster for Physeme's inverse jobs (KubeRay operator, ray.io/v1).
# The head runs the driver (deploy/ray/submit_job.py, through `ray job submit`) and no
# actors (num-cpus 0); each worker pod runs one actor per CPU, each actor owning one
# physeme-worker process. Actors never touch the database: the driver commits.
#   kubectl apply -f deploy/kuberay/raycluster.yaml
#   kubectl port-forward svc/physeme-head-svc 8265:8265
#   ray job submit --address http://127.0.0.1:8265 -- \
#       python /opt/physeme/deploy/ray/submit_job.py --job-id 42 --workers 64
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: physeme
  labels:
    app.kubernetes.io/name: physeme
    app.kubernetes.io/component: ray
spec:
  rayVersion: "2.60.1"   # = ray in orchestrator/requirements.lock (checked by a test)
  enableInTreeAutoscaling: true
  autoscalerOptions:
    idleTimeoutSeconds: 300
    upscalingMode: Default
  headGroupSpec:
    serviceType: ClusterIP
    rayStartParams:
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
    template:
      metadata:
        labels:
          app.kubernetes.io/name: physeme
          app.kubernetes.io/component: ray-head
      spec:
        containers:
          - name: ray-head
            image: physeme:0.1.0
            imagePullPolicy: IfNotPresent
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
            env:
              - name: PHYSEME_STORE_URL
                valueFrom:
                  secretKeyRef: {name: physeme-store, key: url}
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "4", memory: 8Gi}
            lifecycle:
              preStop:
                exec:
                  command: ["/bin/sh", "-c", "ray stop"]
  workerGroupSpecs:
    - groupName: solvers
      replicas: 4
      minReplicas: 1
      maxReplicas: 64
      rayStartParams: {}
      template:
        metadata:
          labels:
            app.kubernetes.io/name: physeme
            app.kubernetes.io/component: ray-worker
        spec:
          containers:
            - name: ray-worker
              image: physeme:0.1.0
              imagePullPolicy: IfNotPresent
              env:
                - name: PHYSEME_WORKER_THREADS
                  value: "1"   # one CPU per actor; parallelism comes from actors
              resources:
                requests: {cpu: "16", memory: 32Gi}
                limits: {cpu: "16", memory: 32Gi}
              lifecycle:
                preStop:
                  exec:
                    command: ["/bin/sh", "-c", "ray stop"]

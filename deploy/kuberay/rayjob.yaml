# One inverse job as a KubeRay RayJob (ray.io/v1): the operator starts a cluster, runs
# the driver (deploy/ray/submit_job.py) for job JOB_ID, and deletes the cluster when the
# driver exits. The job must exist in the store first (`physeme jobs submit`, which
# prints its id); edit --job-id (or drop it to serve every pending job).
#   kubectl create secret generic physeme-store --from-literal=url=postgresql+psycopg://...
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#   kubectl logs -f job/physeme-inverse     # the driver's output
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: physeme-inverse
  labels:
    app.kubernetes.io/name: physeme
    app.kubernetes.io/component: inverse-job
spec:
  entrypoint: python /opt/physeme/deploy/ray/submit_job.py --job-id 1 --workers 64
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  activeDeadlineSeconds: 604800   # a week; the job resumes from its last frames if cut
  backoffLimit: 2                 # new driver attempts; each resumes the job
  submissionMode: K8sJobMode
  runtimeEnvYAML: |
    env_vars:
      PHYSEME_RUNNER_MAX_ATTEMPTS: "3"
  rayClusterSpec:
    rayVersion: "2.60.1"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: physeme:0.1.0
              ports:
                - {containerPort: 6379, name: gcs}
                - {containerPort: 8265, name: dashboard}
              env:
                - name: PHYSEME_STORE_URL
                  valueFrom:
                    secretKeyRef: {name: physeme-store, key: url}
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
    workerGroupSpecs:
      - groupName: solvers
        replicas: 4
        minReplicas: 4
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: physeme:0.1.0
                env:
                  - {name: PHYSEME_WORKER_THREADS, value: "1"}
                resources:
                  requests: {cpu: "16", memory: 32Gi}
                  limits: {cpu: "16", memory: 32Gi}

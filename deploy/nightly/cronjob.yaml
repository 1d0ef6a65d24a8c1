# The nightly physeme rebuild on Kubernetes (batch/v1 CronJob): extract physemes from the
# completed jobs' frame results and the phone labels, build a new versioned set, validate
# it and switch it in atomically (`physeme physemes rebuild`; unchanged inputs make no new
# version; a set that fails validation leaves the current one current and the pod fails).
#   kubectl apply -f deploy/nightly/cronjob.yaml
#   kubectl create job --from=cronjob/physeme-rebuild physeme-rebuild-now   # run it now
apiVersion: batch/v1
kind: CronJob
metadata:
  name: physeme-rebuild
  labels:
    app.kubernetes.io/name: physeme
    app.kubernetes.io/component: physeme-rebuild
spec:
  schedule: "30 2 * * *"        # 02:30 every night
  timeZone: Etc/UTC
  concurrencyPolicy: Forbid      # builders serialise anyway; never queue them
  startingDeadlineSeconds: 3600
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 5
  jobTemplate:
    spec:
      backoffLimit: 1
      activeDeadlineSeconds: 14400
      template:
        metadata:
          labels:
            app.kubernetes.io/name: physeme
            app.kubernetes.io/component: physeme-rebuild
        spec:
          restartPolicy: Never
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
          containers:
            - name: rebuild
              image: physeme:0.1.0
              args: ["physemes", "rebuild", "--labels", "/data/labels", "--output", "json"]
              env:
                - name: PHYSEME_STORE_URL
                  valueFrom:
                    secretKeyRef: {name: physeme-store, key: url}
              resources:
                requests: {cpu: "2", memory: 4Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: data, mountPath: /data, readOnly: true}
          volumes:
            - name: data
              persistentVolumeClaim:
                claimName: physeme-data
                readOnly: true

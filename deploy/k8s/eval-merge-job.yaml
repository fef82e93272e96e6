# Joins the shards of eval-indexed-job.yaml into /results/eval (results.json, results.md,
# figures: what one process writes). Missing, duplicated or mismatched shards fail the Job
# with a message naming the shard (kubectl logs job/uuv-eval-merge).
#
#   kubectl apply -f deploy/k8s/eval-merge-job.yaml
#   kubectl wait --for=condition=complete job/uuv-eval-merge --timeout=10m
apiVersion: batch/v1
kind: Job
metadata:
  name: uuv-eval-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: merge
          image: uuv-lab:latest
          command: ["/bin/sh", "-c"]
          args: ["exec uuv-lab merge --inputs /results/eval-shards/shard-* --out /results/eval"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: ["ALL"] }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: uuv-results }

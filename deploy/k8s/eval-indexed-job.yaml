# The sharded evaluation as a Kubernetes Indexed Job: pod i runs shard i of `completions`
# (`uuv-lab eval --shard auto` reads JOB_COMPLETION_INDEX and UUV_SHARD_COUNT, which must
# equal `completions`) and writes /results/eval-shards/shard-i. Then eval-merge-job.yaml.
#
#   kubectl apply -f deploy/k8s/results-pvc.yaml
#   kubectl apply -f deploy/k8s/eval-indexed-job.yaml
#   kubectl wait --for=condition=complete job/uuv-eval --timeout=2h
apiVersion: batch/v1
kind: Job
metadata:
  name: uuv-eval
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: eval
          image: uuv-lab:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec uuv-lab eval --obstacles 30,50,80 --maps 300 --policy cnn
              --shard auto --threads 1 --out /results/eval-shards/shard-$JOB_COMPLETION_INDEX
          env:
            - name: UUV_SHARD_COUNT
              value: "4" # = spec.completions
            - name: RUST_LOG
              value: warn
          resources:
            requests: { cpu: "1", memory: 512Mi }
            limits: { cpu: "1", memory: 1Gi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: ["ALL"] }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: uuv-results }

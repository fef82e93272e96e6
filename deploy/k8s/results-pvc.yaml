# Shared storage for the shards and the merged result: every pod of the Indexed Job writes its
# shard here, the merge Job reads them all. ReadWriteMany (NFS, CephFS, EFS, Filestore, ...):
# the pods may run on different nodes.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: uuv-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 5Gi

#!/usr/bin/env bash
# Copies the merged evaluation (or, with SHARDS=1, the raw shards too) out of the results
# volume into a local folder, through a short-lived non-root pod that mounts the claim.
#
#   deploy/k8s/collect.sh ./eval-from-k8s
set -euo pipefail
dest=${1:?usage: collect.sh DEST}
pod=uuv-collect-$$
kubectl run "$pod" --image=busybox:1.36 --restart=Never \
    --overrides='{"spec":{"securityContext":{"runAsNonRoot":true,"runAsUser":10001},"containers":[{"name":"c","image":"busybox:1.36","command":["sleep","600"],"volumeMounts":[{"name":"r","mountPath":"/results"}]}],"volumes":[{"name":"r","persistentVolumeClaim":{"claimName":"uuv-results"}}]}}'
trap 'kubectl delete pod "$pod" --wait=false >/dev/null' EXIT
kubectl wait --for=condition=Ready "pod/$pod" --timeout=120s
mkdir -p "$dest"
kubectl cp "$pod:/results/eval" "$dest/eval"
[ "${SHARDS:-0}" = 1 ] && kubectl cp "$pod:/results/eval-shards" "$dest/eval-shards"
echo "collected into $dest"

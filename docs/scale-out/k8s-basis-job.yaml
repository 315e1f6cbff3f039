# Learn one class basis as a Kubernetes Indexed Job: pod I writes the partial basis of
# material I (line I+1 of the MATERIALS list); the merge Job at the end of this file
# (a second document) joins them once all have succeeded:
#
#   kubectl apply -f docs/scale-out/k8s-basis-job.yaml   # creates both; the merge Job
#                                                       # waits for every partial
#
# The scripts between the btfgpu-command markers are what tests/scale_out.rs runs locally.
apiVersion: batch/v1
kind: Job
metadata:
  name: btfgpu-basis-partial
spec:
  completionMode: Indexed
  completions: 11
  parallelism: 11
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: partial
          image: btfgpu:latest
          env:
            - name: MATERIALS
              value: /data/leather.txt
            - name: PARTS
              value: /data/parts
            - name: BTFGPU
              value: btfgpu
          command: ["/bin/sh", "-c"]
          args:
            - |
              # btfgpu-command-begin
              set -eu
              material="$(sed -n "$((JOB_COMPLETION_INDEX + 1))p" "$MATERIALS")"
              [ -n "$material" ] || { echo "no material on line $((JOB_COMPLETION_INDEX + 1))" >&2; exit 1; }
              mkdir -p "$PARTS"
              "$BTFGPU" basis --partial --out "$PARTS/part-$JOB_COMPLETION_INDEX.part" "$material"
              # btfgpu-command-end
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: btfgpu-data
---
apiVersion: batch/v1
kind: Job
metadata:
  name: btfgpu-basis-merge
spec:
  backoffLimit: 6
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: btfgpu:latest
          env:
            - name: MATERIALS
              value: /data/leather.txt
            - name: PARTS
              value: /data/parts
            - name: BASIS
              value: /data/leather.basis
            - name: RANK
              value: "512"
            - name: BTFGPU
              value: btfgpu
          command: ["/bin/sh", "-c"]
          args:
            - |
              # btfgpu-command-begin
              set -eu
              count="$(grep -c . "$MATERIALS")"
              parts=""
              i=0
              while [ "$i" -lt "$count" ]; do
                  # Not yet written: fail, and the Job retries until the partials are there.
                  [ -f "$PARTS/part-$i.part" ] || { echo "waiting for $PARTS/part-$i.part" >&2; exit 1; }
                  parts="$parts $PARTS/part-$i.part"
                  i=$((i + 1))
              done
              # Paths have no spaces: word splitting is intended.
              "$BTFGPU" basis --out "$BASIS" --rank "$RANK" --merge $parts
              # btfgpu-command-end
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: btfgpu-data

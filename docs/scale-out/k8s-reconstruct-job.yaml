# Reconstruct one capture as a Kubernetes Indexed Job: pod I of N writes texel tile I/N
# onto a shared volume; the merge Job below joins them once all have succeeded.
#
#   kubectl apply -f docs/scale-out/k8s-reconstruct-job.yaml   # the tiles
#   kubectl wait --for=condition=complete job/btfgpu-reconstruct
#   kubectl apply -f docs/scale-out/k8s-merge-job.yaml         # the merge
#
# The script between the btfgpu-command markers is what tests/scale_out.rs runs locally,
# once per index, with the same environment variables.
apiVersion: batch/v1
kind: Job
metadata:
  name: btfgpu-reconstruct
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: reconstruct
          image: btfgpu:latest
          env:
            - name: BASIS
              value: /data/class.basis
            - name: CAPTURE
              value: /data/scan
            - name: OUT
              value: /data/out/scan.btf
            - name: TILES
              value: "8"
            - name: LAMBDA
              value: auto
            # One backend and kernel for every tile (bitwise merge): auto, gpu or cpu, and
            # optionally KERNEL (a GPU multiply kernel name).
            - name: BACKEND
              value: auto
            - name: BTFGPU
              value: btfgpu
          command: ["/bin/sh", "-c"]
          args:
            - |
              # btfgpu-command-begin
              set -eu
              mkdir -p "$(dirname "$OUT")"
              "$BTFGPU" reconstruct --basis "$BASIS" --capture "$CAPTURE" --lambda "$LAMBDA" \
                  --backend "${BACKEND:-auto}" ${KERNEL:+--kernel "$KERNEL"} \
                  --tile "$JOB_COMPLETION_INDEX/$TILES" --out "$OUT.tile-$JOB_COMPLETION_INDEX-of-$TILES.btf"
              # btfgpu-command-end
          resources:
            requests:
              cpu: "8"
              memory: 16Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: btfgpu-data

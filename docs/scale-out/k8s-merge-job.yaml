# Join the tiles of k8s-reconstruct-job.yaml (apply once that Job is complete). The script
# between the btfgpu-command markers is what tests/scale_out.rs runs locally.
apiVersion: batch/v1
kind: Job
metadata:
  name: btfgpu-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: btfgpu:latest
          env:
            - name: OUT
              value: /data/out/scan.btf
            - name: TILES
              value: "8"
            - name: BTFGPU
              value: btfgpu
          command: ["/bin/sh", "-c"]
          args:
            - |
              # btfgpu-command-begin
              set -eu
              tiles=""
              i=0
              while [ "$i" -lt "$TILES" ]; do
                  tiles="$tiles $OUT.tile-$i-of-$TILES.btf"
                  i=$((i + 1))
              done
              # Tile paths have no spaces: word splitting is intended.
              "$BTFGPU" merge --out "$OUT" $tiles
              # btfgpu-command-end
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: btfgpu-data

#!/bin/bash
# Join the tiles of slurm-reconstruct.sh into OUT (run after the array job: see there).
#SBATCH --job-name=btfgpu-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=8G
set -euo pipefail
: "${OUT:?set OUT to the merged .btf}"
: "${TILES:?set TILES to the tile count}"
BTFGPU="${BTFGPU:-btfgpu}"
tiles=()
for ((i = 0; i < TILES; i++)); do
    tiles+=("$OUT.tile-$i-of-$TILES.btf")
done
"$BTFGPU" merge --out "$OUT" "${tiles[@]}"

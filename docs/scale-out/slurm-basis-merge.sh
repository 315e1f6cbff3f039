#!/bin/bash
# Join the partial bases of slurm-basis.sh into BASIS (run after the array job: see there).
#SBATCH --job-name=btfgpu-basis-merge
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
set -euo pipefail
: "${MATERIALS:?set MATERIALS to the list slurm-basis.sh read}"
: "${PARTS:?set PARTS to the folder of the partial bases}"
: "${BASIS:?set BASIS to the output basis}"
RANK="${RANK:-512}"
BTFGPU="${BTFGPU:-btfgpu}"
count="$(grep -c . "$MATERIALS")"
parts=()
for ((i = 0; i < count; i++)); do
    parts+=("$PARTS/part-$i.part")
done
"$BTFGPU" basis --out "$BASIS" --rank "$RANK" --merge "${parts[@]}"

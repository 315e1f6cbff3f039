#!/bin/bash
# Learn one class basis as a Slurm array job: task I writes the partial basis of material I
# (line I+1 of the MATERIALS list of .btf paths); slurm-basis-merge.sh joins them.
#
#   sbatch --array=0-10 --export=ALL,MATERIALS=leather.txt,PARTS=parts docs/scale-out/slurm-basis.sh
#   sbatch --dependency=afterok:<array job id> \
#       --export=ALL,MATERIALS=leather.txt,PARTS=parts,BASIS=leather.basis,RANK=512 \
#       docs/scale-out/slurm-basis-merge.sh
#
# The merge is exact: the merged basis equals `btfgpu basis --out BASIS FILES...` over the
# list in its order (tests/scale_out.rs runs both scripts as separate processes).
#SBATCH --job-name=btfgpu-basis-partial
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
set -euo pipefail
: "${MATERIALS:?set MATERIALS to a file listing the .btf paths, one per line}"
: "${PARTS:?set PARTS to the folder for the partial bases}"
: "${SLURM_ARRAY_TASK_ID:?run as an array job (sbatch --array=0-M-1)}"
BTFGPU="${BTFGPU:-btfgpu}"
material="$(sed -n "$((SLURM_ARRAY_TASK_ID + 1))p" "$MATERIALS")"
[ -n "$material" ] || { echo "no material on line $((SLURM_ARRAY_TASK_ID + 1)) of $MATERIALS" >&2; exit 1; }
mkdir -p "$PARTS"
"$BTFGPU" basis --partial --out "$PARTS/part-$SLURM_ARRAY_TASK_ID.part" "$material"

#!/bin/bash
# Reconstruct one capture as a Slurm array job: task I of N writes texel tile I/N.
#
#   sbatch --array=0-7 --export=ALL,BASIS=class.basis,CAPTURE=scan,OUT=scan.btf,TILES=8 \
#       docs/scale-out/slurm-reconstruct.sh
#   sbatch --dependency=afterok:<array job id> --export=ALL,OUT=scan.btf,TILES=8 \
#       docs/scale-out/slurm-merge.sh
#
# Every tile chooses the same lambda (given, or `auto` from rows spread over the whole capture with a fixed
# seed), so the merged file is bitwise the one `btfgpu reconstruct` writes in one run
# (tests/scale_out.rs runs this script and slurm-merge.sh as separate processes), as long
# as every task runs the same backend and kernel: BACKEND (auto, gpu or cpu; auto takes a
# node's GPU where it has one) and KERNEL (a GPU multiply kernel, e.g. wg-16x16-4x4-k8;
# empty: each adapter's tuned choice) pin them; `btfgpu merge` warns when tiles differ.
#SBATCH --job-name=btfgpu-reconstruct
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
set -euo pipefail
: "${BASIS:?set BASIS to the class basis}"
: "${CAPTURE:?set CAPTURE to the capture folder}"
: "${OUT:?set OUT to the merged .btf}"
: "${SLURM_ARRAY_TASK_ID:?run as an array job (sbatch --array=0-N-1)}"
TILES="${TILES:-${SLURM_ARRAY_TASK_COUNT:?set TILES}}"
LAMBDA="${LAMBDA:-auto}"
BACKEND="${BACKEND:-auto}"
BTFGPU="${BTFGPU:-btfgpu}"
"$BTFGPU" reconstruct --basis "$BASIS" --capture "$CAPTURE" --lambda "$LAMBDA" \
    --backend "$BACKEND" ${KERNEL:+--kernel "$KERNEL"} \
    --tile "$SLURM_ARRAY_TASK_ID/$TILES" --out "$OUT.tile-$SLURM_ARRAY_TASK_ID-of-$TILES.btf"

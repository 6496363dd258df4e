#!/usr/bin/env bash
# The full-size SmolMem (SmolVLM2-500M backbone, frozen, 16 of 32 layers, 512 px) on one consumer GPU, bf16.
#
#   recipes/smolvlm2_gpu.sh you/so101_cuerecall [DATASET_ROOT]
#
# Downloads HuggingFaceTB/SmolVLM2-500M-Video-Instruct from the Hub on first use. Batch 8, groups of 8
# frames (memory), the `smolvlm2-gpu` preset (state projection frozen): ~6.6 GiB peak at batch 8, estimated
# by benchmarks/gpu_train_memory.py without a GPU (docs/policy.md); --policy.freeze_connector=false needs ~10.5.
set -euo pipefail
REPO_ID=${1:?dataset repo id}
ROOT=${2:-}
STEPS=${STEPS:-20000}
OUT=${OUT:-outputs/recipes/smolvlm2_$(basename "$REPO_ID")}
BIN=${BIN:-.venv/bin}
"$BIN/smolmem" train --repo-id "$REPO_ID" ${ROOT:+--root "$ROOT"} --output-dir "$OUT" --preset smolvlm2-gpu \
    --device cuda --world-model-steps 2000 --steps "$STEPS"

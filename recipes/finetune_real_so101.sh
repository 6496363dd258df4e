#!/usr/bin/env bash
# Fine-tune SmolMem on a real SO-101 dataset from the Hub (recorded with lerobot-record).
#
#   recipes/finetune_real_so101.sh lerobot/svla_so101_pickplace '{"observation.images.up": "observation.images.top", "observation.images.side": "observation.images.wrist"}'
#
# The rename map (JSON, optional) maps the dataset's camera names to the ones you want the policy to use,
# e.g. so the checkpoint also runs in the twin (top, wrist). Add PRESET=smolvlm2-gpu DEVICE=cuda on a GPU;
# ROOT=<folder> uses a local copy of the dataset instead of downloading it; STEPS / WM_STEPS set the two stages.
set -euo pipefail
REPO_ID=${1:?Hub dataset id, e.g. lerobot/svla_so101_pickplace}
RENAME=${2:-\{\}}
PRESET=${PRESET:-nano-cpu}
DEVICE=${DEVICE:-cpu}
STEPS=${STEPS:-5000}
WM_STEPS=${WM_STEPS:-500}
ROOT=${ROOT:-}
OUT=${OUT:-outputs/recipes/finetune_$(basename "$REPO_ID")}
BIN=${BIN:-.venv/bin}
"$BIN/smolmem" train --repo-id "$REPO_ID" ${ROOT:+--root "$ROOT"} --output-dir "$OUT" --preset "$PRESET" \
    --device "$DEVICE" --world-model-steps "$WM_STEPS" --steps "$STEPS" -- --rename_map="$RENAME" --batch_size=8

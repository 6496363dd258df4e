#!/usr/bin/env bash
# Train or fine-tune SmolMem on a real SO-101 dataset from the Hub (recorded with lerobot-record).
#
#   recipes/finetune_real_so101.sh lerobot/svla_so101_pickplace
#       trains from scratch (world model, then policy) with the dataset's own camera names (here `up`, `side`)
#   POLICY=outputs/recipes/so101_PickPlace_nano/policy/checkpoints/last/pretrained_model \
#   recipes/finetune_real_so101.sh lerobot/svla_so101_pickplace \
#       '{"observation.images.up": "observation.images.top", "observation.images.side": "observation.images.wrist"}'
#       fine-tunes a trained checkpoint (e.g. a twin recipe's), renaming the dataset's cameras to the checkpoint's
#
# LeRobot applies a rename map only into a pretrained policy's features, so RENAME_JSON needs POLICY. A policy
# trained from scratch keeps the dataset's names; run it in the twin with
# `smolmem eval --rename-map '{"observation.images.top": "observation.images.up", ...}'` (twin key -> its key).
# PRESET=smolvlm2-gpu DEVICE=cuda on a GPU; ROOT=<folder> uses a local copy of the dataset instead of
# downloading it; STEPS / WM_STEPS set the stages.
set -euo pipefail
REPO_ID=${1:?Hub dataset id, e.g. lerobot/svla_so101_pickplace}
RENAME=${2:-\{\}}
POLICY=${POLICY:-}
PRESET=${PRESET:-nano-cpu}
DEVICE=${DEVICE:-cpu}
STEPS=${STEPS:-5000}
WM_STEPS=${WM_STEPS:-500}
ROOT=${ROOT:-}
OUT=${OUT:-outputs/recipes/finetune_$(basename "$REPO_ID")}
BIN=${BIN:-.venv/bin}
if [ -n "$POLICY" ]; then
  "$BIN/lerobot-train" --policy.path="$POLICY" --dataset.repo_id="$REPO_ID" ${ROOT:+--dataset.root="$ROOT"} \
      --rename_map="$RENAME" --policy.device="$DEVICE" --policy.push_to_hub=false --steps="$STEPS" \
      --save_freq="$STEPS" --batch_size=8 --output_dir="$OUT"
elif [ "$RENAME" != "{}" ]; then
  echo "a rename map needs POLICY=<checkpoint>: LeRobot renames a dataset's keys only into a pretrained policy's" \
       "features. Train without it (the policy keeps the dataset's camera names) and pass it to" \
       "smolmem eval --rename-map instead." >&2
  exit 2
else
  "$BIN/smolmem" train --repo-id "$REPO_ID" ${ROOT:+--root "$ROOT"} --output-dir "$OUT" --preset "$PRESET" \
      --device "$DEVICE" --world-model-steps "$WM_STEPS" --steps "$STEPS" -- --batch_size=8
fi

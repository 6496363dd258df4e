#!/usr/bin/env bash
# Stage 1 alone: distil the tiny latent world model (frozen-backbone tokens k=8 frames ahead) on a dataset.
#
#   recipes/world_model_pretrain.sh local/so101_conveyor outputs/recipes/so101_Conveyor_nano/dataset
#
# Then train policies on top with --policy.world_model_path=$OUT/checkpoints/last/pretrained_model.
set -euo pipefail
REPO_ID=${1:?dataset repo id}
ROOT=${2:-}
STEPS=${STEPS:-1000}
OUT=${OUT:-outputs/recipes/world_model_$(basename "$REPO_ID")}
BIN=${BIN:-.venv/bin}
PRESET_ARGS=$("$BIN/python" -c "from smolmem.training.presets import preset_args; print(' '.join(preset_args('nano-cpu')))")
# shellcheck disable=SC2086
"$BIN/lerobot-train" --dataset.repo_id="$REPO_ID" ${ROOT:+--dataset.root="$ROOT"} --policy.type=smolmem \
    --policy.device=cpu --policy.push_to_hub=false $PRESET_ARGS --policy.training_stage=world_model \
    --steps="$STEPS" --save_freq="$STEPS" --batch_size=8 --output_dir="$OUT"

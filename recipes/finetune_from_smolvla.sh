#!/usr/bin/env bash
# Fine-tune SmolMem from SmolVLA's community pretraining on a real SO-101 dataset, on one consumer GPU.
#
#   recipes/finetune_from_smolvla.sh you/so101_pickplace data/so101_pickplace
#
# Starts from lerobot/smolvla_base (SMOLVLA=<Hub id or folder> for another SmolVLA checkpoint): its VLM, expert and
# projections in its exact shape, memory and world model added with their read gated shut, so training starts
# from SmolVLA itself (docs/policy.md, "Starting from SmolVLA"). First the dataset's cameras get SmolVLA's names
# (camera1 = top, camera2 = wrist, camera3 = side, as its pretraining named them; in place, no video re-encoding):
# LeRobot applies no rename map to a policy it builds fresh. Stage 1 distils the world model on SmolVLA's frozen image tokens, stage 2 trains the
# policy. Peak memory of a batch-8 step with the smolvlm2-gpu preset (bf16, state projection frozen), estimated
# without a GPU by `benchmarks/gpu_train_memory.py --from-smolvla`: ~8.1 GiB with groups of 8 frames, ~5.3 GiB
# with groups of 4 (this recipe's default, GROUP=4, for an 8 GB card).
set -euo pipefail
REPO_ID=${1:?dataset repo id, e.g. you/so101_pickplace}
ROOT=${2:?local dataset folder (download it first, e.g. with huggingface-cli download --repo-type dataset)}
SMOLVLA=${SMOLVLA:-lerobot/smolvla_base}
GROUP=${GROUP:-4}
STEPS=${STEPS:-20000}
WM_STEPS=${WM_STEPS:-2000}
DEVICE=${DEVICE:-cuda}
OUT=${OUT:-outputs/recipes/from_smolvla_$(basename "$REPO_ID")}
BIN=${BIN:-.venv/bin}
"$BIN/smolmem" curate cameras --repo-id "$REPO_ID" --root "$ROOT" --in-place --style smolvla
"$BIN/smolmem" train --repo-id "$REPO_ID" --root "$ROOT" --output-dir "$OUT" --init-from "$SMOLVLA" \
    --preset smolvlm2-gpu --device "$DEVICE" --world-model-steps "$WM_STEPS" --steps "$STEPS" -- \
    --policy.memory_group_size="$GROUP"

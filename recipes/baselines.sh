#!/usr/bin/env bash
# Baselines on the same data, one command: LeRobot's ACT and SmolMem with memory off, next to SmolMem,
# all evaluated by `smolmem eval` on the same held-out seeds and collected into one results table.
#
#   recipes/baselines.sh so101 CueRecall      # after recipes/twin_nano_cpu.sh so101 CueRecall
#
# Variants (ablations of the papers): VARIANTS="smolmem memory_off wm_off fifo add act" (default: all).
set -euo pipefail
ROBOT=${1:?robot}
TASK=${2:?task}
STEPS=${STEPS:-1500}
EVAL_EPISODES=${EVAL_EPISODES:-50}
WM_STEPS=${WM_STEPS:-150}
OUT=${OUT:-outputs/recipes/${ROBOT}_${TASK}_nano}
BIN=${BIN:-.venv/bin}
VARIANTS=${VARIANTS:-"smolmem memory_off wm_off fifo add act"}
NAME=local/${ROBOT}_$(echo "$TASK" | tr '[:upper:]' '[:lower:]')
# lerobot-train, with every frame's frozen prefix encoded once and shared by the SmolMem variants
# (smolmem/training/prefill.py; ~3 GB per 12k frames under $OUT/prefix_cache)
TRAIN="$BIN/python -m smolmem.training.prefill"
export SMOLMEM_PREFIX_CACHE_DIR=${SMOLMEM_PREFIX_CACHE_DIR:-$OUT/prefix_cache}
PRESET=$("$BIN/python" -c "from smolmem.training.presets import preset_args; print(' '.join(preset_args('nano-cpu')))")
COMMON="--dataset.repo_id=$NAME --dataset.root=$OUT/dataset --policy.device=cpu --policy.push_to_hub=false \
--steps=$STEPS --save_freq=$STEPS --batch_size=8"
SMOL="--policy.type=smolmem $PRESET --policy.scheduler_warmup_steps=50 --policy.scheduler_decay_steps=$STEPS"
WM="$OUT/train/world_model/checkpoints/last/pretrained_model"
[ -d "$WM" ] || "$BIN/lerobot-train" $COMMON $SMOL --policy.training_stage=world_model --steps="$WM_STEPS" --save_freq="$WM_STEPS" \
    --output_dir="$OUT/train/world_model"
for v in $VARIANTS; do
  run="$OUT/variants/$v"
  case $v in
    smolmem)    args="$SMOL --policy.world_model_path=$WM" ;;
    memory_off) args="$SMOL --policy.world_model_path=$WM --policy.use_memory=false --policy.keep_streams=true --batch_size=32" ;;
    wm_off)     args="$SMOL --policy.use_world_model=false" ;;
    fifo)       args="$SMOL --policy.world_model_path=$WM --policy.memory_consolidation=fifo" ;;
    add)        args="$SMOL --policy.world_model_path=$WM --policy.memory_fusion=add" ;;
    act)        args="--policy.type=act --policy.pretrained_backbone_weights=null --policy.chunk_size=50 --policy.n_action_steps=25" ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
  # shellcheck disable=SC2086
  [ -d "$run/checkpoints/last" ] || $TRAIN $COMMON $args --output_dir="$run"
  "$BIN/smolmem" eval --policy "$run/checkpoints/last/pretrained_model" --robot "$ROBOT" --task "$TASK" \
      --episodes "$EVAL_EPISODES" --output "$OUT/eval/$v"
done
"$BIN/smolmem" results "$OUT/eval" --out "$OUT/results.md" --variants "${VARIANTS// /,}"

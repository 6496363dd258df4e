#!/usr/bin/env bash
# The ablation columns of docs/results.md on a finished demo's dataset, same preset, steps and seeds as the demo:
#
#   benchmarks/ablations.sh outputs/demo/<date> [VARIANTS]     # default: "smolmem_wm fifo add act"
#
# smolmem_wm: memory + world model (stage 1 then 2); fifo / add: the demo's smolmem with FIFO consolidation /
# additive fusion; act: LeRobot's ACT. Each is evaluated on both demo tasks; then docs/results.md is regenerated.
set -euo pipefail
DEMO=${1:?a finished smolmem demo folder}
VARIANTS=${2:-"smolmem_wm fifo add act"}
BIN=${BIN:-.venv/bin}
STEPS=$("$BIN/python" -c "import json;print(json.load(open('$DEMO/demo_state.json'))['plan']['steps'])")
EVAL_EPISODES=$("$BIN/python" -c "import json;print(json.load(open('$DEMO/demo_state.json'))['plan']['eval_episodes'])")
PRESET=$("$BIN/python" -c "from smolmem.training.presets import PRESETS; print(' '.join(PRESETS['nano-cpu']))")
OUT=${OUT:-$DEMO/ablations}
COMMON="--dataset.repo_id=smolmem/demo_so101 --dataset.root=$DEMO/dataset --policy.device=cpu --policy.push_to_hub=false \
--steps=$STEPS --save_freq=$STEPS --log_freq=25 --batch_size=8"
SMOL="--policy.type=smolmem $PRESET --policy.scheduler_warmup_steps=$((STEPS / 30)) --policy.scheduler_decay_steps=$STEPS"
for v in $VARIANTS; do
  run="$OUT/train/$v"
  case $v in
    smolmem_wm)
      WM="$OUT/train/world_model/checkpoints/last/pretrained_model"
      # shellcheck disable=SC2086
      [ -d "$WM" ] || "$BIN/lerobot-train" $COMMON $SMOL --policy.training_stage=world_model --steps=100 \
          --save_freq=100 --output_dir="$OUT/train/world_model" > "$OUT/world_model.log" 2>&1
      args="$SMOL --policy.world_model_path=$WM" ;;
    fifo) args="$SMOL --policy.use_world_model=false --policy.memory_consolidation=fifo" ;;
    add)  args="$SMOL --policy.use_world_model=false --policy.memory_fusion=add" ;;
    act)  args="--policy.type=act --policy.pretrained_backbone_weights=null --policy.chunk_size=50 --policy.n_action_steps=25" ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
  mkdir -p "$OUT"
  start=$(date +%s)
  # shellcheck disable=SC2086
  [ -d "$run/checkpoints/last" ] || "$BIN/lerobot-train" $COMMON $args --output_dir="$run" > "$OUT/$v.log" 2>&1
  echo "$v trained in $(( $(date +%s) - start )) s" | tee -a "$OUT/times.txt"
  for task in CueRecall PickPlace; do
    [ -f "$OUT/eval/$v/$task/eval_info.json" ] || "$BIN/smolmem" eval --policy "$run/checkpoints/last/pretrained_model" \
        --task "$task" --episodes "$EVAL_EPISODES" --videos 0 --output "$OUT/eval/$v/$task"
  done
done
"$BIN/smolmem" results "$DEMO/eval" "$OUT/eval" --out docs/results.md \
    --variants "smolmem,memory_off,smolmem_wm,fifo,add,act"

#!/usr/bin/env bash
# The ablation columns and the Conveyor row (docs/results.md, "Memory and its ablations"), with the demo's preset, steps and seeds:
#
#   benchmarks/ablations.sh outputs/demo/<date> [VARIANTS] [CONVEYOR_VARIANTS]
#       VARIANTS           trained on the demo's dataset, evaluated on CueRecall and PickPlace
#                          (default "smolmem_wm fifo add act")
#       CONVEYOR_VARIANTS  trained on a Conveyor dataset recorded here with the demo's protocol (as many expert
#                          episodes as the demo's PickPlace, seeds 0, 1, ...), evaluated on Conveyor (default "smolmem memory_off smolmem_wm";
#                          "" skips the row)
#
# smolmem / memory_off: as the demo trains them; smolmem_wm: memory + world model (stage 1, 100 steps, then
# frozen); fifo / add: smolmem with FIFO consolidation / additive fusion; act: LeRobot's ACT.
# Finished runs and evaluations are kept, so re-running continues. Training times go to $OUT/results.json;
# at the end $OUT/results.md is generated from the demo's and these evaluations.
set -euo pipefail
DEMO=${1:?a finished smolmem demo folder}
VARIANTS=${2-"smolmem_wm fifo add act"}
CONVEYOR_VARIANTS=${3-"smolmem memory_off smolmem_wm"}
BIN=${BIN:-.venv/bin}
OUT=${OUT:-$DEMO/ablations}
# lerobot-train through smolmem.training.prefill: the SmolMem variants encode each frame once and share it
export SMOLMEM_PREFIX_CACHE_DIR=${SMOLMEM_PREFIX_CACHE_DIR:-$OUT/prefix_cache}
plan() { "$BIN/python" -c "import json;print(json.load(open('$DEMO/demo_state.json'))['plan']['$1'])"; }
STEPS=$(plan steps)
EVAL_EPISODES=$(plan eval_episodes)
# Conveyor gets as many demonstrations as the demo's PickPlace (older demos: episodes_per_task)
EPISODES=$("$BIN/python" -c "import json;p=json.load(open('$DEMO/demo_state.json'))['plan'];print(p.get('episodes_per_task') or p['episodes']['PickPlace'])")
BATCH=$(plan batch_size)
GROUP=$(plan group_size)
PRESET=$("$BIN/python" -c "from smolmem.training.presets import preset_args; print(' '.join(preset_args('nano-cpu')))")
SMOL="--policy.type=smolmem $PRESET --policy.device=cpu --policy.push_to_hub=false --steps=$STEPS --save_freq=$STEPS \
--log_freq=25 --policy.scheduler_warmup_steps=$((STEPS / 30)) --policy.scheduler_decay_steps=$STEPS"
mkdir -p "$OUT"

# train_and_eval NAME VARIANT REPO_ID ROOT RUNS_DIR TASKS...
train_and_eval() {
  local name=$1 v=$2 repo=$3 root=$4 runs=$5; shift 5
  local data="--dataset.repo_id=$repo --dataset.root=$root" run="$runs/train/$v" args batch=$BATCH
  case $v in
    smolmem) args="$SMOL --policy.use_world_model=false" ;;
    memory_off) args="$SMOL --policy.use_memory=false --policy.keep_streams=true --policy.use_world_model=false"; batch=$((BATCH * GROUP)) ;;
    smolmem_wm)
      local wm="$runs/train/world_model/checkpoints/last/pretrained_model"
      # shellcheck disable=SC2086
      [ -d "$wm" ] || "$BIN/lerobot-train" $data $SMOL --policy.training_stage=world_model --steps=100 \
          --save_freq=100 --batch_size="$BATCH" --output_dir="$runs/train/world_model" > "$runs/world_model.log" 2>&1
      args="$SMOL --policy.world_model_path=$wm" ;;
    fifo) args="$SMOL --policy.use_world_model=false --policy.memory_consolidation=fifo" ;;
    add) args="$SMOL --policy.use_world_model=false --policy.memory_fusion=add" ;;
    act) args="--policy.type=act --policy.device=cpu --policy.push_to_hub=false --policy.pretrained_backbone_weights=null \
--policy.chunk_size=50 --policy.n_action_steps=25 --num_workers=1 --steps=$STEPS --save_freq=$STEPS --log_freq=25" ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
  if [ ! -d "$run/checkpoints/last" ]; then
    local start; start=$(date +%s)
    # shellcheck disable=SC2086
    "$BIN/python" -m smolmem.training.prefill $data $args --batch_size="$batch" --output_dir="$run" > "$runs/$v.log" 2>&1
    "$BIN/python" - "$OUT/results.json" "$name" "$STEPS" "$batch" "$(( $(date +%s) - start ))" <<'EOF'
import json, os, sys
from smolmem.demo.report import hardware
path, name, steps, batch, seconds = sys.argv[1:]
data = json.load(open(path)) if os.path.exists(path) else {"rows": [], "training": {}, "hardware": hardware()}
data["training"][name] = {"steps": int(steps), "batch_size": int(batch), "seconds": float(seconds)}
json.dump(data, open(path + ".tmp", "w"), indent=2)
os.replace(path + ".tmp", path)
EOF
  fi
  for task in "$@"; do
    [ -f "$runs/eval/$v/$task/eval_info.json" ] || "$BIN/smolmem" eval --policy "$run/checkpoints/last/pretrained_model" \
        --task "$task" --episodes "$EVAL_EPISODES" --videos 0 --output "$runs/eval/$v/$task"
  done
}

for v in $VARIANTS; do
  train_and_eval "$v" "$v" smolmem/demo_so101 "$DEMO/dataset" "$OUT" CueRecall PickPlace
done
if [ -n "$CONVEYOR_VARIANTS" ]; then
  CONV="$OUT/conveyor"
  mkdir -p "$CONV"
  if [ ! -f "$CONV/recorded" ]; then
    resume=""; [ -f "$CONV/dataset/meta/info.json" ] && resume="--resume"
    # shellcheck disable=SC2086
    "$BIN/smolmem" sim record --task Conveyor --episodes "$EPISODES" --repo-id smolmem/demo_conveyor \
        --root "$CONV/dataset" $resume
    touch "$CONV/recorded"
  fi
  for v in $CONVEYOR_VARIANTS; do
    train_and_eval "Conveyor $v" "$v" smolmem/demo_conveyor "$CONV/dataset" "$CONV" Conveyor
  done
fi
"$BIN/smolmem" results "$DEMO/eval" "$DEMO/results.json" "$OUT" --out "$OUT/results.md" \
    --variants "smolmem,memory_off,smolmem_wm,fifo,add,act"

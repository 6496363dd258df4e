"""`smolmem eval`: a checkpoint (local or Hub) on a twin task over N seeds, in parallel; JSON, plot, videos."""

from __future__ import annotations

import json
from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy checkpoint on a twin task (parallel, JSON, plot, videos)",
                       description="Runs the checkpoint on N seeded episodes of a twin task with LeRobot's own "
                                   "rollout (one worker gives the same episodes as lerobot-eval --env.type=smolmem "
                                   "--eval.batch_size=1 --seed=SEED) and writes eval_info.json, success.png and "
                                   "videos with the memory gate drawn.")
    p.add_argument("--policy", required=True, help="pretrained_model folder or Hub model id")
    p.add_argument("--task", default="CueRecall", help="PickPlace, CueRecall, Conveyor or a full id like "
                                                       "SO100PickPlace-v0 (default CueRecall)")
    p.add_argument("--robot", default="so101", help="so101 or so100 when --task is a short name (default so101)")
    p.add_argument("--episodes", type=int, default=20, help="episodes (default 20)")
    p.add_argument("--seed", type=int, default=100_000,
                   help="first seed; episode i uses SEED+i (default 100000, held out from recorded data)")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--videos", type=int, default=2, help="episodes to render as MP4 (default 2)")
    p.add_argument("--output", type=Path, required=True, help="output folder")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--image-size", type=int, default=None,
                   help="twin camera resolution (default: the checkpoint's image size)")
    p.add_argument("--cameras", default=None,
                   help="comma-separated twin cameras (default: the ones the checkpoint was trained on)")
    p.add_argument("--rename-map", default="{}", help='JSON map of task keys to checkpoint keys, e.g. '
                                                      '\'{"observation.images.top": "observation.images.front"}\'')
    p.add_argument("--state-noise-cm", type=float, default=0.0,
                   help="for a checkpoint that reads the sim's privileged environment state: offset its object and "
                        "goal position by a Gaussian of this many cm per episode, as a perception error would")
    p.add_argument("--perception", default=None,
                   help="for a checkpoint trained on the layout (--environment-state layout): a `smolmem perception "
                        "train` model folder; the policy then reads what it sees in the first frame, not the sim's "
                        "state, so it runs on pixels alone")
    p.add_argument("--n-action-steps", type=int, default=None,
                   help="actions executed from each predicted chunk before the next is predicted (default: the "
                        "checkpoint's n_action_steps; at most its chunk_size)")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="SmolMem: each chunk's flow starts from the episode's noise times this, 0 to 1 (default: the "
                        "checkpoint's inference_noise_scale; 0: its most typical chunk)")
    p.add_argument("--dtype", choices=("auto", "float32", "bfloat16", "int8"), default=None,
                   help="SmolMem inference dtype (default: the checkpoint's; nano-cpu checkpoints say auto, which is "
                        "bfloat16 only on a CPU with native bf16: `smolmem info` shows this CPU's path)")
    p.add_argument("--bf16", action="store_true", help="the same as --dtype bfloat16")
    p.add_argument("--language-probe", choices=("other", "blank"), default=None,
                   help="PickPlace: does the policy read the instruction? 'other' names the distractor's colour "
                        "instead (success: placing that cube), 'blank' gives no instruction")
    p.set_defaults(func=cmd_eval)


def task_id(task: str, robot: str) -> str:
    from smolmem.schema import GYM_NAMESPACE, ROBOTS
    from smolmem.schema import task_id as schema_task_id
    from smolmem.sim.tasks import TASKS

    if task.endswith("-v0"):
        return task.removeprefix(f"{GYM_NAMESPACE}/")
    if task not in TASKS:
        raise SmolMemError(f"unknown task {task!r}: choose one of {sorted(TASKS)} (or a full id like "
                           f"{schema_task_id(ROBOTS[0], task)})")
    if robot.upper() not in ROBOTS:
        raise SmolMemError(f"unknown robot {robot!r}: choose {' or '.join(r.lower() for r in ROBOTS)}")
    return schema_task_id(robot, task)


def _overrides(args) -> dict:
    dtype = "bfloat16" if args.bf16 else args.dtype
    overrides = {"inference_dtype": dtype} if dtype else {}
    if args.n_action_steps is not None:
        if args.n_action_steps < 1:
            raise SmolMemError("--n-action-steps must be at least 1")
        overrides["n_action_steps"] = args.n_action_steps
    return overrides | noise_scale_override(args.noise_scale)


def noise_scale_override(scale: float | None) -> dict[str, float]:
    """The policy override that `--noise-scale` asks for ({} when not given); outside 0-1 a clear error."""
    if scale is None:
        return {}
    if not 0 <= scale <= 1:
        raise SmolMemError(f"--noise-scale is {scale:g}: use a value from 0 (every chunk from zero noise) to 1 (the "
                           "noise the policy was trained from)")
    return {"inference_noise_scale": scale}


def cmd_eval(args) -> int:
    from tqdm import tqdm

    from smolmem.evaluate.plots import plot_success
    from smolmem.evaluate.rollouts import EvalSpec, evaluate

    try:
        rename = json.loads(args.rename_map)
    except json.JSONDecodeError as err:
        raise SmolMemError(f"--rename-map is not valid JSON ({err.msg}): e.g. '{{\"a\": \"b\"}}'") from err
    spec = EvalSpec(policy_path=args.policy, task=task_id(args.task, args.robot), episodes=args.episodes,
                    start_seed=args.seed, workers=args.workers, videos=args.videos, output_dir=args.output,
                    device=args.device, image_size=args.image_size,
                    cameras=args.cameras.split(",") if args.cameras else None,
                    rename_map=rename, policy_overrides=_overrides(args),
                    environment_state_noise=args.state_noise_cm / 100, layout_perception=args.perception,
                    language_probe=args.language_probe)
    bar = tqdm(total=args.episodes, desc=f"eval {spec.task}", unit="ep")
    wins = 0

    def progress(item: dict) -> None:
        nonlocal wins
        wins += item["success"]
        bar.update(1)
        bar.set_postfix(success=f"{wins}/{bar.n}")

    info = evaluate(spec, progress)
    bar.close()
    s = info["summary"]
    plot_success([{"task": spec.task, "variant": Path(str(args.policy)).name, **s}], args.output / "success.png")
    print(f"{spec.task}: {s['successes']}/{s['n']} = {s['pc_success']:.1f}% "
          f"(95% CI {s['ci95'][0]:.1f}-{s['ci95'][1]:.1f}) in {info['eval_s']:.0f} s")
    if s["failures"]:
        print("failed: " + ", ".join(f"{n} {how}" for how, n in s["failures"].items()))
    print(f"results: {args.output / 'eval_info.json'}")
    return 0

"""Success against training minutes: every saved checkpoint of a `lerobot-train` / `smolmem train` run evaluated
on the same seeds. Prints a table, writes (adds its rows to) a JSON with the CPU it ran on.

    .venv/bin/python benchmarks/learning_curve.py smolmem=OUT/train/policy --perception OUT/perception/model \\
        --started 2026-12-22T03:40:00 --task SO101PickPlace-v0 --episodes 100 --seed 100000
    .venv/bin/python benchmarks/learning_curve.py act=outputs/act_run --started ... (no perception: ACT alone) \\
        --plot docs/img/learning_curve.png --compare smolmem   # this run's curve beside the stored "smolmem" one
    .venv/bin/python benchmarks/learning_curve.py --plot docs/img/learning_curve.png --compare smolmem,act  # redraw

LABEL=RUN is a training output folder holding `checkpoints/<step>/pretrained_model` (save some with
`--save_freq`). With --perception (a SmolMem run told the layout), each checkpoint carries that perception, as
`smolmem perception attach` writes it, so it runs on pixels alone. A checkpoint's minutes are from --started (when
the training command began, prefix encoding included) to when it was written; for a run that reads a perception
trained before it, give the time the perception's training began, so both are counted (ACT learns its vision in
its own run). Evaluate on the validation block (100000, …) while choosing; the test block (200000, …) is for the
one reported run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from datetime import datetime
from pathlib import Path


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model folder) of each numbered checkpoint of a training run, by step."""
    found = [(int(d.name), d / "pretrained_model") for d in (run / "checkpoints").glob("[0-9]*")
             if (d / "pretrained_model" / "config.json").is_file()]
    if not found:
        raise SystemExit(f"{run} has no checkpoints/<step>/pretrained_model: train with --save_freq to keep some")
    return sorted(found)


def started_at(text: str) -> float:
    """Seconds since the epoch from an ISO time (local time when no zone is given) or a number."""
    try:
        return float(text)
    except ValueError:
        return datetime.fromisoformat(text).timestamp()


def plot(runs: list[dict], path: Path) -> None:
    """Success against minutes of stored runs, the CPUs and seed blocks they were measured on in the title."""
    from smolmem.evaluate.plots import plot_learning_curves

    cpus = sorted({r.get("cpu", {}).get("name") or r.get("cpu", {}).get("model", "?") for r in runs})
    seeds = sorted({f"{r['seeds'][0]}–{r['seeds'][1] - 1}" for r in runs})
    tasks = sorted({r["task"] for r in runs})
    plot_learning_curves(runs, path, f"{', '.join(tasks)}, seeds {', '.join(seeds)} ({', '.join(cpus)})")
    print(f"wrote {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="LABEL=RUN_FOLDER", nargs="?",
                   help="the run to evaluate (leave out with --plot to redraw stored runs only)")
    p.add_argument("--started", help="when the training command began (ISO time or epoch seconds)")
    p.add_argument("--perception", type=Path, default=None, help="a layout perception each checkpoint carries")
    p.add_argument("--task", default="SO101PickPlace-v0")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=100000, help="first seed (default: the validation block)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/learning_curve.json"))
    p.add_argument("--plot", type=Path, default=None, help="also draw success against minutes to this PNG")
    p.add_argument("--compare", default="", help="comma-separated labels of stored runs drawn beside this one")
    args = p.parse_args()
    label, sep, folder = (args.run or "").partition("=")
    if args.run is None and args.plot is None:
        p.error("give LABEL=RUN_FOLDER to evaluate, or --plot PNG --compare LABELS to redraw stored runs")
    if args.run is not None and (not sep or args.started is None):
        p.error(f"{args.run!r}: give LABEL=RUN_FOLDER and --started")
    compare = [c for c in args.compare.split(",") if c]
    old = json.loads(args.out.read_text()) if args.out.is_file() else {"runs": []}
    stored = {r["label"] for r in old["runs"]}
    if missing := [c for c in compare if c not in stored and c != label]:
        p.error(f"--compare {','.join(missing)}: no such run in {args.out} (it has {', '.join(sorted(stored))})")
    if args.run is None:
        plot([r for c in compare for r in old["runs"] if r["label"] == c], args.plot)
        return
    os.environ.setdefault("MUJOCO_GL", "egl")
    from smolmem.evaluate.rollouts import EvalSpec, evaluate
    from smolmem.numerics.cpu import machine_record
    from smolmem.perception.attach import attach_to_checkpoint

    start = started_at(args.started)
    rows = []
    scratch = Path(tempfile.mkdtemp(prefix="learning_curve."))
    try:
        for step, model in checkpoints(Path(folder)):
            minutes = ((model.parent / "training_state" / "training_step.json").stat().st_mtime - start) / 60
            policy = model
            if args.perception is not None:
                policy = attach_to_checkpoint(model, args.perception, scratch / f"{step:06d}")
            info = evaluate(EvalSpec(policy_path=str(policy), task=args.task, episodes=args.episodes,
                                     start_seed=args.seed, workers=args.workers, videos=0,
                                     output_dir=scratch / f"eval_{step:06d}"))
            wins = sum(bool(e["success"]) for e in info["per_episode"])
            rows.append({"label": label, "step": step, "train_minutes": round(minutes, 1), "successes": wins,
                         "n": len(info["per_episode"]), "pc_success": round(100 * wins / len(info["per_episode"]), 1)})
            print(f"{label:<12} step {step:>6}  {minutes:6.1f} min  {wins:>4}/{len(info['per_episode'])}", flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    run = {"label": label, "run": folder, "perception": str(args.perception) if args.perception else None,
           "task": args.task, "seeds": [args.seed, args.seed + args.episodes], **machine_record(), "rows": rows}
    old["runs"] = [r for r in old["runs"] if r["label"] != label] + [run]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(old, indent=2))
    print(f"wrote {args.out}")
    if args.plot is not None:
        plot([r for c in compare for r in old["runs"] if r["label"] == c and c != label] + [run], args.plot)


if __name__ == "__main__":
    main()

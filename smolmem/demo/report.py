"""The demo's report folder: results.json, report.md (success with 95% CIs, goals), plots, rollout video."""

from __future__ import annotations

import json
from pathlib import Path

from smolmem.demo.layout import TRAIN_PREFIX, WORLD_MODEL, RunLayout, eval_of
from smolmem.demo.plan import SEEING
from smolmem.evaluate.plots import plot_losses, plot_success
from smolmem.numerics import choose_path
from smolmem.paths import write_atomic
from smolmem.training.lerobot_runs import read_loss_curve

CUE_SPOTS = 3  # CueRecall's default K: chance is 1/K


def hardware() -> str:
    path = choose_path()
    return f"{path.cpu.name}, {path.cpu.cores} cores ({path.cpu.isa}), {path.dtype} numeric path, no GPU used"


def trained(stages: dict) -> dict[str, dict]:
    """Each finished training run's record, by run name (a variant, `seeing` or the world model)."""
    return {k.removeprefix(TRAIN_PREFIX): v for k, v in stages.items() if k.startswith(TRAIN_PREFIX) or k == WORLD_MODEL}


def loss_curves(out: Path, state: dict) -> dict[str, list[tuple[int, float]]]:
    """Each finished training run's loss curve, read once from its log's progress lines."""
    layout = RunLayout(Path(out))
    return {run: read_loss_curve(layout.train_log(run)) for run in trained(state.get("stages", {}))}


def collect_results(out: Path, state: dict, curves: dict[str, list[tuple[int, float]]] | None = None) -> dict:
    curves = loss_curves(out, state) if curves is None else curves
    stages = state.get("stages", {})
    rows = []
    for name, info in stages.items():
        evaluated = eval_of(name, info)
        if evaluated is None:
            continue
        variant, task = evaluated
        rows.append({"task": task, "variant": variant, "n": info["n"], "successes": info["successes"],
                     "pc_success": info["pc_success"], "ci95": info["ci95"], "mean_gate": info.get("mean_gate"),
                     "failures": info.get("failures") or {}, "eval_s": info["seconds"]})
    training = trained(stages)
    perception = stages.get("perception")
    for variant, info in training.items():
        curve = curves.get(variant)
        info["final_loss"] = curve[-1][1] if curve else None
    return {"rows": rows, "training": training, "record": stages.get("record", {}),
            "record_pick_place": stages.get("record_pick_place"), "perception": perception, "hardware": hardware(),
            "chance": {"CueRecall": 1 / CUE_SPOTS}}


def goals(results: dict) -> list[dict]:
    """The issue's targets for the default run, checked against what was measured."""
    def pc(task: str, variant: str) -> float | None:
        row = next((r for r in results["rows"] if r["task"] == task and r["variant"] == variant), None)
        return None if row is None else row["pc_success"]

    chance = 100 * results["chance"]["CueRecall"]
    # PickPlace's goal (issue 24's): met by the checkpoint that sees the layout itself when it ran
    pick = SEEING if pc("PickPlace", SEEING) is not None else "smolmem"
    checks = [("CueRecall, memory on", pc("CueRecall", "smolmem"), ">= 80%", lambda v: v >= 80),
              ("CueRecall, memory off", pc("CueRecall", "memory_off"), f"<= {chance + 15:.0f}% (chance + 15)",
               lambda v: v <= chance + 15),
              (f"PickPlace, {pick}", pc("PickPlace", pick), ">= 80%", lambda v: v >= 80)]
    return [{"what": w, "measured": v, "goal": g, "met": None if v is None else bool(ok(v))} for w, v, g, ok in checks]


def concat_videos(paths: list[Path], out: Path) -> Path | None:
    import av

    from smolmem.viz.video import write_mp4

    def frames():
        for path in paths:
            with av.open(str(path)) as container:
                for frame in container.decode(video=0):
                    yield frame.to_ndarray(format="rgb24")

    return write_mp4(frames(), out) if paths else None


def demonstrations(plan) -> str:
    """"75 CueRecall (25 layouts x 3 cues) + 25 PickPlace demonstrations" for a plan."""
    parts = []
    for task in plan.tasks:
        n = plan.episodes[task]
        cycled = f" ({n // CUE_SPOTS} layouts × {CUE_SPOTS} cues)" if task == "CueRecall" and plan.cue_cycle else ""
        parts.append(f"{n} {task}{cycled}")
    if plan.seeing:
        parts.append(f"{plan.seeing_episodes} PickPlace")
    return " + ".join(parts) + " demonstrations"


def write_report(out: Path, state: dict, plan) -> Path:
    out = Path(out)
    layout = RunLayout(out)
    curves = loss_curves(out, state)
    results = collect_results(out, state, curves)
    results["goals"] = goals(results)
    results["plan"] = state.get("plan", {})
    plots = layout.plots
    plot_success(results["rows"], plots / "success.png", chance=results["chance"])
    plot_losses({v: c for v, c in curves.items() if c}, plots / "loss.png")
    videos = [v for variant, task in plan.runs()  # SmolMem's rollouts first
              for v in sorted((layout.eval_dir(variant, task) / "videos").glob("*.mp4"))]
    rollout = concat_videos(videos, layout.rollouts)
    rrds = sorted(layout.eval_root.glob("*/*/rerun/*.rrd"))
    write_atomic(layout.results, json.dumps(results, indent=2))

    lines = ["# smolmem demo report", "",
             f"Hardware: {results['hardware']}. Plan: {demonstrations(plan)}, "
             f"{plan.steps} training steps per memory variant (batch {plan.batch_size}, memory groups of "
             f"{plan.group_size})" + (f", {plan.seeing_steps} for `{SEEING}`" if plan.seeing else "") + ", "
             f"{plan.eval_episodes} evaluation episodes per task on held-out seeds"
             + (" — **quick smoke run, numbers mean nothing**" if plan.quick else "") + ".", "",
             "## Success on held-out seeds", "",
             "| task | variant | success | % | 95% CI | mean memory gate |", "|---|---|---|---|---|---|"]
    for r in results["rows"]:
        gate = "" if r["mean_gate"] is None else f"{r['mean_gate']:.2f}"
        lines.append(f"| {r['task']} | {r['variant']} | {r['successes']}/{r['n']} | {r['pc_success']:.1f} | "
                     f"{r['ci95'][0]:.1f}–{r['ci95'][1]:.1f} | {gate} |")
    for r in results["rows"]:
        if r["failures"]:
            lines += ["", f"{r['task']}, {r['variant']}: the failed episodes "
                      + ", ".join(f"{n} {how}" for how, n in r["failures"].items()) + "."]
    lines += ["", f"Chance on CueRecall (K = {CUE_SPOTS}) is {100 / CUE_SPOTS:.1f}%."]
    if results.get("perception"):
        info = results["perception"]
        err = info["held_out"]
        lines += ["", f"`{SEEING}`: one checkpoint on pixels, learnt from the PickPlace recording alone (what "
                  "lerobot-record writes on a real arm). Each demonstration is labelled with where the gripper closed "
                  "on the cube and opened over the goal (forward kinematics of its joints); a PickPlace-only policy "
                  "(memory off) is told those labels, and a small CNN inside the same checkpoint reads them from the "
                  f"first frame's cameras and instruction. The CNN's error on {info.get('held_out_episodes')} held-out "
                  f"episodes' labels: the cube {err['object_xy_cm']:.2f} cm, the goal {err['goal_xy_cm']:.2f} cm "
                  f"(RMS, in the table plane), the cube's yaw {err['object_yaw_deg']:.1f}°. Run it alone: "
                  f"`lerobot-eval --policy.path={layout.seeing_checkpoint} --env.type=smolmem "
                  "--env.task=SO101PickPlace-v0`."]
    lines += ["", "## Goals", "",
              "| what | measured | goal | met |", "|---|---|---|---|"]
    for g in results["goals"]:
        measured = "—" if g["measured"] is None else f"{g['measured']:.1f}%"
        met = "—" if g["met"] is None else ("yes" if g["met"] else "no")
        lines.append(f"| {g['what']} | {measured} | {g['goal']} | {met} |")
    lines += ["", "## Training", "", "| run | steps | batch | minutes | final loss |", "|---|---|---|---|---|"]
    for name, info in results["training"].items():
        loss = "—" if info.get("final_loss") is None else f"{info['final_loss']:.3f}"
        lines.append(f"| {name} | {info.get('steps')} | {info.get('batch_size', plan.batch_size)} | "
                     f"{info['seconds'] / 60:.1f} | {loss} |")
    rec = results["record"]
    lines += ["", "## Files", "",
              f"- dataset (LeRobotDataset v3): `{layout.dataset}` — {rec.get('episodes')} episodes, "
              f"{rec.get('frames')} frames",
              *([f"- PickPlace dataset: `{layout.dataset_pick_place}` — "
                 f"{results['record_pick_place'].get('episodes')} episodes; labelled with where the gripper closed and "
                 f"opened (`observation.environment_state`): `{layout.dataset_labelled}`"]
                if results.get("record_pick_place") else []),
              *([f"- layout perception: `{results['perception']['model']}` (load with `LayoutPerception.load`); "
                 f"PickPlace's one checkpoint, the policy with it inside: `{layout.seeing_checkpoint}`"]
                if results.get("perception") else []),
              *[f"- checkpoint `{v}`: `{info['checkpoint']}` (load with `SmolMemPolicy.from_pretrained`)"
                for v, info in results["training"].items() if "checkpoint" in info],
              "- plots: `plots/success.png`, `plots/loss.png`",
              f"- rollouts with the memory gate drawn: `{rollout.name if rollout else 'none'}`",
              *[f"- Rerun recording: `{p.relative_to(out)}` (open with `rerun {p.relative_to(out)}`)" for p in rrds],
              "- numbers: `results.json` (this table is generated from it)", "",
              "![success](plots/success.png) ![loss](plots/loss.png)", ""]
    return write_atomic(layout.report, "\n".join(lines))

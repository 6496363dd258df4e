"""Generates the results table (tasks x variants, with 95% CIs) from `smolmem eval` and demo JSON files.

The table goes between `<!-- results:begin -->` and `<!-- results:end -->` of a Markdown file
(docs/results.md); the text around the markers is the authors' and is kept as it is.
"""

from __future__ import annotations

import json
from pathlib import Path

from smolmem.evaluate.rollouts import checkpoint_name
from smolmem.evaluate.stats import success_summary
from smolmem.paths import write_atomic

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
TASK_ORDER = ("PickPlace", "CueRecall", "Conveyor")


def _short_task(task: str) -> str:
    name = task.removeprefix("smolmem/").removesuffix("-v0")
    return name[5:] if name[:5] in ("SO101", "SO100") else name


def _robot(task: str) -> str:
    name = task.removeprefix("smolmem/")
    return name[:5] if name[:5] in ("SO101", "SO100") else ""


def load_rows(paths: list[Path]) -> tuple[list[dict], dict]:
    """Rows {task, robot, variant, n, successes, pc_success, ci95, seeds} and per-variant training info."""
    files: list[Path] = []
    for p in map(Path, paths):
        files += sorted(p.rglob("eval_info.json")) + sorted(p.rglob("results.json")) if p.is_dir() else [p]
    rows, training = [], {}
    for file in files:
        data = json.loads(file.read_text())
        if "per_episode" in data and "task" in data:  # smolmem eval
            variant = data.get("spec", {}).get("label") or checkpoint_name(data["policy"])
            s = success_summary([e["success"] for e in data["per_episode"]])
            rows.append({"task": _short_task(data["task"]), "robot": _robot(data["task"]), "variant": variant,
                         "seeds": data.get("seeds"), **s})
        elif "rows" in data and "training" in data:  # a demo's results.json
            for name, info in data["training"].items():
                training[name] = {**info, "hardware": data.get("hardware")}
    # one row per (task, robot, variant): the last file wins
    merged = {(r["task"], r["robot"], r["variant"]): r for r in rows}
    return list(merged.values()), training


def render_table(rows: list[dict], training: dict, variants: list[str] | None = None) -> str:
    variants = variants or list(dict.fromkeys(r["variant"] for r in rows))
    tasks = list(TASK_ORDER) + sorted({r["task"] for r in rows} - set(TASK_ORDER))
    robots = sorted({r["robot"] for r in rows}) or [""]
    out = ["| task | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for task in tasks:
        for robot in robots:
            cells = []
            for v in variants:
                r = next((x for x in rows if x["task"] == task and x["robot"] == robot and x["variant"] == v), None)
                cells.append("not run" if r is None else
                             f"{r['pc_success']:.0f}% ({r['successes']}/{r['n']}; {r['ci95'][0]:.0f}–{r['ci95'][1]:.0f})")
            out.append(f"| {robot} {task} | " + " | ".join(cells) + " |")
    out += ["", "Cells: success on held-out seeds (successes/episodes; Wilson 95% CI).", ""]
    if training:
        out += ["| variant | steps | batch | training minutes | hardware |", "|---|---|---|---|---|"]
        for name, info in training.items():
            out.append(f"| {name} | {info.get('steps', '—')} | {info.get('batch_size', '—')} | "
                       f"{info.get('seconds', 0) / 60:.1f} | {info.get('hardware') or '—'} |")
        out.append("")
    seeds = sorted({tuple(r["seeds"]) for r in rows if r.get("seeds")})
    if seeds:
        out.append("Evaluation seeds: " + ", ".join(f"{a}–{b - 1}" for a, b in seeds) + ".")
    return "\n".join(out)


def update_markdown(path: Path, table: str) -> Path:
    """Replace the generated block of `path` (created with the markers if missing); atomic write."""
    path = Path(path)
    text = path.read_text() if path.is_file() else f"# Results\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text = text.rstrip() + f"\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{table}\n{END}{tail}"
    return write_atomic(path, new)

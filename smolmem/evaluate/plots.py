"""PNG plots of results: success per task and variant (with 95% CIs), training loss curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smolmem.paths import atomic_file


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # headless
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
    return Path(path)


def plot_success(rows: list[dict], path: Path, chance: dict[str, float] | None = None) -> Path:
    """rows: {"task", "variant", "pc_success", "ci95": [lo, hi], "n"}; grouped bars per task."""
    plt = _pyplot()
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    width = 0.8 / max(1, len(variants))
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(tasks) * max(1, len(variants)) / 2, 3.6))
    for j, variant in enumerate(variants):
        xs, ys, errs = [], [], [[], []]
        for i, task in enumerate(tasks):
            row = next((r for r in rows if r["task"] == task and r["variant"] == variant), None)
            if row is None:
                continue
            xs.append(i + (j - (len(variants) - 1) / 2) * width)
            ys.append(row["pc_success"])
            errs[0].append(row["pc_success"] - row["ci95"][0])
            errs[1].append(row["ci95"][1] - row["pc_success"])
        ax.bar(xs, ys, width, yerr=np.array(errs), capsize=3, label=variant)
    for i, task in enumerate(tasks):
        if chance and task in chance:
            ax.hlines(100 * chance[task], i - 0.45, i + 0.45, colors="k", linestyles="dotted")
    ax.set_xticks(range(len(tasks)), tasks)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("success on held-out seeds (95% CI; dotted: chance)", fontsize=9)
    return _save(fig, path)


def plot_losses(curves: dict[str, list[tuple[int, float]]], path: Path) -> Path:
    """curves: variant -> [(step, loss), ...]."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, points in curves.items():
        if points:
            steps, losses = zip(*points, strict=True)
            ax.plot(steps, losses, label=name)
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_learning_curves(runs: list[dict], path: Path, title: str = "") -> Path:
    """runs: {"label", "rows": [{"train_minutes", "successes", "n"}, ...]}; success (95% CI) against minutes."""
    from smolmem.evaluate.stats import wilson_interval

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    for run in runs:
        rows = sorted(run["rows"], key=lambda r: r["train_minutes"])
        xs = [r["train_minutes"] for r in rows]
        ys = [100 * r["successes"] / r["n"] for r in rows]
        cis = [wilson_interval(r["successes"], r["n"]) for r in rows]
        errs = np.array([[y - 100 * lo for y, (lo, _) in zip(ys, cis, strict=True)],
                         [100 * hi - y for y, (_, hi) in zip(ys, cis, strict=True)]])
        ax.errorbar(xs, ys, yerr=errs, marker="o", capsize=3, label=run["label"])
    ax.set_xlabel("training minutes (this CPU)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.set_xlim(left=0)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or "success on held-out seeds against training time (95% CI)", fontsize=9)
    return _save(fig, path)

"""Generates results tables for Markdown pages from stored JSON, so that no number on a page is typed by hand.

Tables: tasks x variants (with 95% CIs) from a user's `smolmem eval` and demo folders, between
`<!-- results:begin -->` and `<!-- results:end -->`; the project's headline, between
`<!-- headline:begin -->` and `<!-- headline:end -->` of docs/results.md, whose rows
(benchmarks/results/headline.json) each point at one row of a stored result file; and docs/policy.md's CPU
latency tables (`benchmarks/policy_latency.py`'s JSON), between `<!-- latency:begin -->` and
`<!-- latency:end -->`. The text around the markers is the authors' and is kept as it is.
"""

from __future__ import annotations

import json
from pathlib import Path

from smolmem.evaluate.rollouts import checkpoint_name
from smolmem.evaluate.stats import success_summary
from smolmem.paths import write_atomic
from smolmem.schema import parse_task_id

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
HEADLINE_BEGIN, HEADLINE_END = "<!-- headline:begin -->", "<!-- headline:end -->"
LATENCY_BEGIN, LATENCY_END = "<!-- latency:begin -->", "<!-- latency:end -->"
# docs/policy.md's tables, in order
LATENCY_FILES = ("policy_latency.json", "policy_latency_bf16_avx512.json", "policy_latency_fp32_avx2.json",
                 "policy_latency_from_smolvla.json")
POLICY_NAMES = {"smolvla": "SmolVLA", "smolmem": "SmolMem", "smolmem-from-smolvla": "SmolMem from SmolVLA"}
BLOCK_TITLES = {"test": "Test blocks (seeds no setting was chosen on; each touched once, to report)",
                "validation": "Validation blocks (the seeds settings were chosen on: optimistic)"}
TASK_ORDER = ("PickPlace", "CueRecall", "Conveyor")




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
            robot, task = parse_task_id(data["task"])
            rows.append({"task": task, "robot": robot, "variant": variant,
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


def _cpu(data: dict) -> str:
    """The CPU a result file says it was measured on, in a few words."""
    for key in ("meta", "machine"):
        info = data.get(key)
        if isinstance(info, dict) and isinstance(info.get("cpu"), dict):
            cpu = info["cpu"]
            return f"{cpu.get('name') or cpu.get('model', '?')}, {cpu.get('isa') or cpu.get('torch_capability', '?')}, " \
                   f"{info.get('numeric_path', 'fp32' if not cpu.get('native_bf16') else 'bf16')}"
    hardware = data.get("hardware")
    return hardware.split(",")[0].replace("(R)", "") if isinstance(hardware, str) else "not recorded"


def headline_rows(spec_path: Path) -> list[dict]:
    """Resolve each headline entry to its stored result: {task, route, block, seeds, n, successes, ci95, ...}.

    An entry names `source` (a JSON file beside the spec) and `match` (keys one element of its `rows` has);
    `seeds` and `block` come from that row unless the entry gives them. A missing file, no matching row or
    more than one is an error naming the entry, so a renamed result cannot leave a stale number on the page.
    """
    spec_path = Path(spec_path)
    spec = json.loads(spec_path.read_text())
    out = []
    for entry in spec["rows"]:
        source = spec_path.parent / entry["source"]
        if not source.is_file():
            raise ValueError(f"headline row {entry['route']!r}: no result file {source}")
        data = json.loads(source.read_text())
        found = [r for r in data.get("rows", []) if all(r.get(k) == v for k, v in entry["match"].items())]
        if len(found) != 1:
            raise ValueError(f"headline row {entry['route']!r}: {len(found)} rows of {source.name} match "
                             f"{entry['match']} (need exactly one)")
        row = found[0]
        s = success_summary([True] * row["successes"] + [False] * (row["n"] - row["successes"]))
        block = entry.get("block") or row.get("block")
        if block not in BLOCK_TITLES:
            raise ValueError(f"headline row {entry['route']!r}: block must be one of {sorted(BLOCK_TITLES)}")
        out.append({**entry, **s, "block": block, "seeds": entry.get("seeds") or row.get("seeds"),
                    "cpu": _cpu(data)})
    return out


def render_headline(spec_path: Path) -> str:
    """The headline tables (test blocks, then validation blocks) as Markdown."""
    rows = headline_rows(spec_path)
    out: list[str] = []
    for block, title in BLOCK_TITLES.items():
        mine = [r for r in rows if r["block"] == block]
        if not mine:
            continue
        out += [f"**{title}**", "", "| task | route | seeds | success (95% CI) | CPU | result file | rerun |",
                "|---|---|---|---|---|---|---|"]
        for r in mine:
            a, b = r["seeds"]
            out.append(f"| {r['task']} | {r['route']} | {a}–{b - 1} | **{r['successes']}/{r['n']} = "
                       f"{r['pc_success']:.0f}%** ({r['ci95'][0]:.0f}–{r['ci95'][1]:.0f}) | {r['cpu']} | "
                       f"`{r['source']}` | `{r['reproduce']}` |")
        out.append("")
    return "\n".join(out).rstrip()


def update_markdown(path: Path, table: str, begin: str = BEGIN, end: str = END) -> Path:
    """Replace the generated block of `path` between `begin` and `end` (added if missing); atomic write."""
    path = Path(path)
    text = path.read_text() if path.is_file() else f"# Results\n\n{begin}\n{end}\n"
    if begin not in text or end not in text:
        text = text.rstrip() + f"\n\n{begin}\n{end}\n"
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{table}\n{end}{tail}"
    return write_atomic(path, new)



def render_latency(path: Path) -> str:
    """`benchmarks/policy_latency.py`'s JSON as docs/policy.md's table, under the CPU it was measured on."""
    path = Path(path)
    data = json.loads(path.read_text())

    def s(row: dict, key: str) -> str:
        return f"{row[key]:.2f} s" if row.get(key) is not None else ""

    out = [f"**{_cpu(data)}** (`benchmarks/results/{path.name}`)", "",
           "| row | fresh 50-action chunk | × SmolVLA | memory write | chunk right after a write | memory + WM off "
           "| memory + WM add | peak RSS × SmolVLA |", "|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        name = f"{POLICY_NAMES[r['policy']]} {r['image_size']} px {r['precision']}"
        add = r.get("memory_world_model_overhead_pc")
        out.append(f"| {name} | {s(r, 'chunk_s')} | {r['chunk_ratio_vs_smolvla']:.2f} | {s(r, 'memory_write_s')} | "
                   f"{s(r, 'chunk_after_write_s')} | {s(r, 'chunk_memory_off_s')} | "
                   f"{'' if add is None else f'{add:+.0f} %'} | {r['rss_ratio_vs_smolvla']:.2f} |")
    return "\n".join(out)


def render_latencies(results_dir: Path) -> str:
    return "\n\n".join(render_latency(Path(results_dir) / name) for name in LATENCY_FILES)

"""`smolmem results`: regenerate the results table (docs/results.md) from eval and demo JSON files."""

from __future__ import annotations

from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("results", help="regenerate the results table from smolmem eval / demo JSON",
                       description="Reads every eval_info.json and demo results.json under the given paths and "
                                   "writes a tasks x variants table between the results markers of --out.")
    p.add_argument("paths", nargs="+", type=Path, help="eval output folders, demo folders or JSON files")
    p.add_argument("--out", type=Path, default=Path("docs/results.md"), help="Markdown file (default docs/results.md)")
    p.add_argument("--variants", default=None, help="comma-separated column order (default: as found)")
    p.set_defaults(func=cmd_results)


def cmd_results(args) -> int:
    from smolmem.evaluate.results_table import load_rows, render_table, update_markdown

    missing = [str(p) for p in args.paths if not p.exists()]
    if missing:
        raise SmolMemError(f"no such file or folder: {', '.join(missing)}")
    rows, training = load_rows(args.paths)
    if not rows:
        raise SmolMemError("found no eval_info.json under the given paths: run smolmem eval (or smolmem demo) first")
    table = render_table(rows, training, args.variants.split(",") if args.variants else None)
    print(f"wrote {update_markdown(args.out, table)} ({len(rows)} results)")
    return 0

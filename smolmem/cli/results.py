"""`smolmem results`: results tables from JSON — your evaluations, or the project's headline in docs/results.md."""

from __future__ import annotations

from pathlib import Path

from smolmem.errors import SmolMemError

HEADLINE_SPEC = Path("benchmarks/results/headline.json")


def add_parser(sub) -> None:
    p = sub.add_parser("results", help="results tables from smolmem eval / demo JSON",
                       description="Reads every eval_info.json and demo results.json under the given paths and "
                                   "writes a tasks x variants table between the results markers of --out; with "
                                   "--headline, regenerates docs/results.md's headline and docs/policy.md's latency tables "
                                   "from benchmarks/results.")
    p.add_argument("paths", nargs="*", type=Path, help="eval output folders, demo folders or JSON files")
    p.add_argument("--out", type=Path, default=None,
                   help="Markdown file (default outputs/results.md; with --headline docs/results.md)")
    p.add_argument("--variants", default=None, help="comma-separated column order (default: as found)")
    p.add_argument("--headline", action="store_true",
                   help=f"render the rows of {HEADLINE_SPEC} (each a stored result) instead of eval folders")
    p.set_defaults(func=cmd_results)


def cmd_results(args) -> int:
    from smolmem.evaluate.results_table import (
        HEADLINE_BEGIN,
        HEADLINE_END,
        LATENCY_BEGIN,
        LATENCY_END,
        load_rows,
        render_headline,
        render_latencies,
        render_table,
        update_markdown,
    )

    if args.headline:
        if args.paths:
            raise SmolMemError("--headline reads benchmarks/results/headline.json: give no paths with it")
        if not HEADLINE_SPEC.is_file():
            raise SmolMemError(f"no {HEADLINE_SPEC} here: run smolmem results --headline from the repository root")
        try:
            table = render_headline(HEADLINE_SPEC)
        except ValueError as e:
            raise SmolMemError(f"{e}: fix the row in {HEADLINE_SPEC}") from e
        out = args.out or Path("docs/results.md")
        print(f"wrote {update_markdown(out, table, HEADLINE_BEGIN, HEADLINE_END)}")
        if args.out is None:  # the project's pages: docs/policy.md's latency tables come from JSON too
            latency = render_latencies(HEADLINE_SPEC.parent)
            print(f"wrote {update_markdown(Path('docs/policy.md'), latency, LATENCY_BEGIN, LATENCY_END)}")
        return 0
    if not args.paths:
        raise SmolMemError("give eval output folders, demo folders or JSON files (or --headline)")
    missing = [str(p) for p in args.paths if not p.exists()]
    if missing:
        raise SmolMemError(f"no such file or folder: {', '.join(missing)}")
    rows, training = load_rows(args.paths)
    if not rows:
        raise SmolMemError("found no eval_info.json under the given paths: run smolmem eval (or smolmem demo) first")
    table = render_table(rows, training, args.variants.split(",") if args.variants else None)
    out = args.out or Path("outputs/results.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"wrote {update_markdown(out, table)} ({len(rows)} results)")
    return 0

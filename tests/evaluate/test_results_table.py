"""The results-table generator: numbers from eval JSON, 'not run' for missing cells, authors' text kept."""

import json
import re
from pathlib import Path

import pytest

from smolmem.evaluate.results_table import (
    BEGIN,
    END,
    HEADLINE_BEGIN,
    HEADLINE_END,
    headline_rows,
    load_rows,
    render_headline,
    render_table,
    update_markdown,
)


def _eval_info(path, task, label, successes):
    path.mkdir(parents=True)
    info = {"task": task, "policy": f"/runs/{label}/checkpoints/last/pretrained_model",
            "seeds": [100000, 100000 + len(successes)],
            "per_episode": [{"seed": 100000 + i, "success": s} for i, s in enumerate(successes)],
            "spec": {"label": label}}
    (path / "eval_info.json").write_text(json.dumps(info))


def test_table_from_eval_json_and_markdown_update(tmp_path):
    _eval_info(tmp_path / "a", "SO101CueRecall-v0", "smolmem", [True] * 8 + [False] * 2)
    _eval_info(tmp_path / "b", "SO101CueRecall-v0", "memory_off", [True] * 3 + [False] * 7)
    _eval_info(tmp_path / "c", "SO101PickPlace-v0", "smolmem", [True] * 5 + [False] * 5)
    rows, training = load_rows([tmp_path])
    table = render_table(rows, training, ["smolmem", "memory_off", "act"])
    lines = table.splitlines()
    assert lines[0] == "| task | smolmem | memory_off | act |"
    pick = next(line for line in lines if "PickPlace" in line)
    cue = next(line for line in lines if "CueRecall" in line)
    assert lines.index(pick) < lines.index(cue)  # PickPlace, CueRecall, Conveyor order
    assert "80% (8/10; 49–94)" in cue and "30% (3/10; 11–60)" in cue and cue.endswith("not run |")
    assert "50% (5/10; 24–76)" in pick and pick.count("not run") == 2
    conveyor = next(line for line in lines if "Conveyor" in line)
    assert conveyor.count("not run") == 3  # every task has a row, measured or not
    doc = tmp_path / "results.md"
    doc.write_text(f"# Results\n\nOur words before.\n\n{BEGIN}\nold table\n{END}\n\nOur words after.\n")
    update_markdown(doc, table)
    text = doc.read_text()
    assert "old table" not in text and "Our words before." in text and "Our words after." in text
    assert text.count(BEGIN) == 1 and "8/10" in text


REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "benchmarks" / "results"


def _fractions_in(value, found: set) -> None:
    if isinstance(value, dict):
        if isinstance(value.get("successes"), int) and isinstance(value.get("n"), int):
            found.add((value["successes"], value["n"]))
        for v in value.values():
            _fractions_in(v, found)
    elif isinstance(value, list):
        for v in value:
            _fractions_in(v, found)


def test_results_page_headline_is_the_stored_results():
    """docs/results.md's headline is exactly what benchmarks/results renders: nobody edits a number by hand."""
    page = (REPO / "docs" / "results.md").read_text()
    generated = page.split(HEADLINE_BEGIN, 1)[1].split(HEADLINE_END, 1)[0].strip()
    assert generated == render_headline(RESULTS / "headline.json"), \
        "docs/results.md is stale: run .venv/bin/smolmem results --headline"
    rows = headline_rows(RESULTS / "headline.json")
    assert {r["block"] for r in rows} == {"test", "validation"}
    assert all(r["cpu"] != "not recorded" for r in rows)


def test_the_policy_pages_latency_tables_are_the_stored_benchmarks():
    """docs/policy.md's CPU latency tables are what benchmarks/results/policy_latency*.json render, each under the
    CPU it was measured on."""
    from smolmem.evaluate.results_table import LATENCY_BEGIN, LATENCY_END, render_latencies

    page = (REPO / "docs" / "policy.md").read_text()
    generated = page.split(LATENCY_BEGIN, 1)[1].split(LATENCY_END, 1)[0].strip()
    assert generated == render_latencies(RESULTS), "docs/policy.md is stale: run .venv/bin/smolmem results --headline"
    amd = json.loads((RESULTS / "policy_latency_fp32_avx2.json").read_text())
    row = next(r for r in amd["rows"] if r["name"] == "smolmem-256-fp32")
    assert "AMD EPYC" in generated  # each table under the CPU it was measured on, its figures those of the JSON
    assert f"| SmolMem 256 px fp32 | {row['chunk_s']:.2f} s | {row['chunk_ratio_vs_smolvla']:.2f} |" in generated


PAGES = ["docs/results.md", "README.md", "recipes/README.md", "docs/twins.md", "docs/policy.md", "docs/serving.md",
         "docs/curation.md", "docs/hardware.md"]
NOT_RESULTS = {(360, 4095), (2, 3)}  # a joint's degrees per encoder step, a fraction of a grid: arithmetic, not runs
EVAL_BLOCKS = (20, 40, 50, 100, 200)  # episodes a quoted "k of N" or "a → b of N" counts (not "16 of 32 layers")


def _quoted_fractions(text: str) -> set[tuple[int, int]]:
    fractions = {(int(k), int(n)) for k, n in re.findall(r"\b(\d+)/(\d+)\b", text)}
    for a, b, n in re.findall(r"\b(\d+)(?: → (\d+))? of (\d+)\b", text):
        if int(n) in EVAL_BLOCKS:
            fractions |= {(int(k), int(n)) for k in (a, b) if k}
    return fractions - NOT_RESULTS


def test_quoted_fractions_are_read_in_both_forms():
    assert _quoted_fractions("61/100 and 85 → 87 of 100, 16 of 32 layers, 360/4095°") == {(61, 100), (85, 100),
                                                                                          (87, 100)}


@pytest.mark.parametrize("page", PAGES)
def test_every_success_fraction_on_a_page_is_in_a_stored_result(page):
    found: set = set()
    for file in RESULTS.glob("*.json"):
        _fractions_in(json.loads(file.read_text()), found)
    fractions = _quoted_fractions((REPO / page).read_text())
    if page in ("docs/results.md", "README.md", "recipes/README.md"):  # the pages that must quote results
        assert fractions, f"{page} quotes no success fraction: the check would prove nothing"
    assert fractions <= found, f"{page} quotes fractions in no benchmarks/results JSON: {sorted(fractions - found)}"


def test_headline_row_that_matches_nothing_names_itself(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps({"rows": [{"name": "a", "n": 10, "successes": 7, "block": "test",
                                                             "seeds": [1, 11]}]}))
    spec = {"rows": [{"task": "T", "route": "my route", "source": "r.json", "match": {"name": "b"}, "reproduce": "x"}]}
    (tmp_path / "headline.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="my route.*0 rows"):
        headline_rows(tmp_path / "headline.json")
    spec["rows"][0]["match"] = {"name": "a"}
    (tmp_path / "headline.json").write_text(json.dumps(spec))
    table = render_headline(tmp_path / "headline.json")
    assert "**7/10 = 70%**" in table and "Test blocks" in table and "Validation" not in table


def test_the_from_smolvla_memory_figures_are_the_stored_estimates():
    """docs/policy.md's and the recipe's GPU memory figures for a fine-tune from SmolVLA are the JSON's."""
    page = (REPO / "docs" / "policy.md").read_text()
    recipe = (REPO / "recipes" / "finetune_from_smolvla.sh").read_text()
    for suffix, in_recipe in (("", True), ("_group4", True), ("_statetrained", False)):
        peak = json.loads((RESULTS / f"gpu_train_memory_estimate_from_smolvla{suffix}.json").read_text())["peak_gib"]
        assert f"~{peak:.1f} GiB" in page, (suffix, peak)
        assert not in_recipe or f"~{peak:.1f} GiB" in recipe, (suffix, peak)

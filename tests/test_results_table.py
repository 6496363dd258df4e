"""The results-table generator: numbers from eval JSON, 'not run' for missing cells, authors' text kept."""

import json

from smolmem.evaluate.results_table import BEGIN, END, load_rows, render_table, update_markdown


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

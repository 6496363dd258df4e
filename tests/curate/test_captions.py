"""Captioning: the transformers path end to end on a random-weight SmolVLM (offline: its words are noise),
a fixed-text captioner for what is written, the per-episode cache, and answer normalisation."""

import pytest
from recordings import Episode, Recording, tree_state

from smolmem.curate import captions
from smolmem.curate.operations import Target, caption
from smolmem.curate.random_vlm import save_random_smolvlm
from smolmem.curate.store import open_meta

LONG = " ".join(["then the robot should carefully"] * 6)


class Fixed:
    name = "fixed-text"

    def __init__(self, text: str):
        self.text, self.calls, self.shapes = text, 0, []

    def describe(self, frames, prompt):
        self.calls += 1
        self.shapes.append([[im.size for im in group] for group in frames])
        return [self.text] * len(frames)


@pytest.fixture
def placeholder_dataset(recording, tmp_path, monkeypatch):
    monkeypatch.setenv("SMOLMEM_CACHE", str(tmp_path / "cache"))
    return recording(Recording(cameras={"top": (32, 48)}, episodes=[
        Episode(task="task"), Episode(task="put the red cube in the bowl"), Episode(task=""), Episode(task=LONG)]))


@pytest.mark.parametrize("answer,expected", [
    ("Assistant: pick up the red cube and put it in the bowl. Then stop.", "Pick up the red cube and put it in the bowl."),
    ('"Move the block left"\nmore text', "Move the block left."),
    ("Task: task", None), ("", None),
])
def test_answers_become_one_short_instruction(answer, expected):
    assert captions.normalise_instruction(answer) == expected


def test_only_placeholder_and_paragraph_tasks_are_captioned_and_written(placeholder_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = placeholder_dataset
    stub = Fixed("pick up the blue cube and place it on the plate")
    before = tree_state(root)
    changes = caption(repo, root, Target(dry_run=True), captioner=stub, frames=3, batch_size=2)
    assert [c.episode for c in changes] == [0, 2, 3] and tree_state(root) == before
    assert stub.calls == 2 and stub.shapes[0] == [[(48, 32)] * 3] * 2  # 3 key frames (w x h) per episode
    out = tmp_path / "captioned"
    changes = caption(repo, root, Target(out_root=out), captioner=stub, frames=3, batch_size=2)
    assert stub.calls == 2 and all(c.cached for c in changes)  # the dry run's answers were reused
    ds = LeRobotDataset(repo, root=out)
    tasks = {ep: ds.meta.episodes[ep]["tasks"][0] for ep in range(4)}
    new = "Pick up the blue cube and place it on the plate."
    assert tasks == {0: new, 1: "put the red cube in the bowl", 2: new, 3: new}
    assert ds[0]["task"] == new
    assert open_meta(repo, root).total_tasks == 4  # the source keeps its own


def test_the_transformers_path_runs_a_smolvlm_folder_offline(placeholder_dataset, tmp_path):
    repo, root = placeholder_dataset
    model = save_random_smolvlm(tmp_path / "random-smolvlm")
    vlm = captions.TransformersCaptioner(str(model), max_new_tokens=6)
    changes = caption(repo, root, Target(dry_run=True), captioner=vlm, frames=2)
    assert len(changes) == 3 and not any(c.cached for c in changes)
    assert all(c.new is None or c.new.endswith(".") for c in changes)


def test_a_model_that_cannot_be_loaded_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from smolmem.errors import SmolMemError

    with pytest.raises(SmolMemError, match="captioning model"):
        captions.TransformersCaptioner("HuggingFaceTB/not-a-cached-vlm")

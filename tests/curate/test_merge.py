"""Merging an SO-100 recording in -100..100 with odd camera names and an SO-101 one in degrees: normalised,
merged by LeRobot, and trainable; what cannot be reconciled is refused before anything is written."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from recordings import Recording, read_as

from smolmem.curate.merge import Source
from smolmem.curate.operations import merge
from smolmem.curate.units import DEGREES, RANGE, read_column
from smolmem.errors import SmolMemError

BIN = Path(sys.executable).parent


@pytest.fixture
def two_arms(recording):
    a = recording(Recording(cameras={"front_view": (32, 32), "hand": (32, 32)}, units=RANGE,
                            robot_type="so100_follower"), name="so100_range")
    b = recording(Recording(cameras={"front": (32, 32), "wrist": (32, 32)}, units=DEGREES,
                            robot_type="so101_follower"), name="so101_degrees")
    return a, b


def test_heterogeneous_datasets_merge_after_normalisation(two_arms, calibration_file, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    (ra, a), (rb, b) = two_arms
    out = tmp_path / "merged"
    with pytest.raises(SmolMemError, match="give its arm's calibration"):
        merge([Source(ra, a), Source(rb, b)], "local/merged", out)
    assert not out.exists()
    plans = merge([Source(ra, a, calibration_file), Source(rb, b)], "local/merged", out, robot_type="so101_follower")
    assert [p["unit_action"] for p in plans] == ["convert", "declare"]
    ds = LeRobotDataset("local/merged", root=out)
    assert ds.meta.total_episodes == 4 and ds.meta.robot_type == "so101_follower"
    assert sorted(ds.meta.video_keys) == ["observation.images.front", "observation.images.wrist"]
    merged = read_column(out, "observation.state")
    n_a = len(read_column(a, "observation.state"))
    from recordings import _raw_trajectory

    raw = np.concatenate([_raw_trajectory(40, e, None) for e in range(2)])
    np.testing.assert_allclose(merged[:n_a, :5], read_as(raw, DEGREES)[:, :5], atol=0.16)  # A, now in degrees
    np.testing.assert_allclose(merged[n_a:], read_column(b, "observation.state"), atol=1e-5)
    assert json.loads((out / "meta" / "info.json").read_text())["features"]["action"]["info"]["joint_units"] == DEGREES
    ds[0], ds[len(ds) - 1]


def test_what_cannot_be_reconciled_is_refused_with_every_reason(recording, tmp_path):
    ra, a = recording(Recording(cameras={"top": (32, 32)}, units=DEGREES), name="a")
    rb, b = recording(Recording(cameras={"top": (48, 32)}, units=DEGREES, fps=15, robot_type="koch_follower"), name="b")
    out = tmp_path / "merged"
    with pytest.raises(SmolMemError) as err:
        merge([Source(ra, a), Source(rb, b)], "local/m", out)
    message = str(err.value)
    assert "15 fps" in message and "koch_follower" in message and "different sizes" in message
    assert not out.exists()


@pytest.mark.slow
def test_lerobot_train_accepts_a_merged_dataset(two_arms, calibration_file, tmp_path):
    (ra, a), (rb, b) = two_arms
    out = tmp_path / "merged"
    merge([Source(ra, a, calibration_file), Source(rb, b)], "local/merged", out)
    run = tmp_path / "run"
    proc = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=smolmem", "--policy.backbone=tiny",
                           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.use_world_model=false",
                           "--policy.push_to_hub=false", "--policy.device=cpu", "--policy.image_size=32",
                           "--dataset.repo_id=local/merged", f"--dataset.root={out}", "--steps=2", "--batch_size=2",
                           "--num_workers=0", f"--output_dir={run}", "--save_freq=2"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("operation", ["repair", "resample", "caption"])
def test_lerobot_train_accepts_what_each_writing_operation_produces(recording, tmp_path, monkeypatch, operation):
    from recordings import Episode

    from smolmem.curate.operations import Target, caption, repair, resample

    monkeypatch.setenv("SMOLMEM_CACHE", str(tmp_path / "cache"))
    faulty = operation == "repair"  # the others are given a clean recording
    repo, root = recording(Recording(cameras={"top": (32, 32)}, units="degrees",
                                     episodes=[Episode(), Episode(fault="nan" if faulty else None), Episode(task="task")]))
    out = tmp_path / operation
    if operation == "repair":
        repair(repo, root, Target(out_root=out))
    elif operation == "resample":
        resample(repo, root, Target(out_root=out), 15)
    else:
        class Fixed:
            name = "fixed"

            def describe(self, frames, prompt):
                return ["pick up the red cube"] * len(frames)

        caption(repo, root, Target(out_root=out), captioner=Fixed())
    run = tmp_path / "run"
    proc = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=smolmem", "--policy.backbone=tiny",
                           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.use_world_model=false",
                           "--policy.push_to_hub=false", "--policy.device=cpu", "--policy.image_size=32",
                           f"--dataset.repo_id={repo}", f"--dataset.root={out}", "--steps=1", "--batch_size=2",
                           "--num_workers=0", f"--output_dir={run}", "--save_freq=1"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_an_operation_whose_result_would_not_load_is_refused_and_writes_nothing(recording, tmp_path, monkeypatch):
    """LeRobot's task rewrite turns a NaN state into a null that no loader reads: caught before it lands."""
    from recordings import Episode, tree_state

    from smolmem.curate.operations import Target, caption

    monkeypatch.setenv("SMOLMEM_CACHE", str(tmp_path / "cache"))
    repo, root = recording(Recording(cameras={"top": (32, 32)}, episodes=[Episode(fault="nan"), Episode(task="task")]))
    before = tree_state(root)

    class Fixed:
        name = "fixed"

        def describe(self, frames, prompt):
            return ["pick up the red cube"] * len(frames)

    with pytest.raises(SmolMemError, match="does not load.*curate repair"):
        caption(repo, root, Target(out_root=tmp_path / "out"), captioner=Fixed())
    assert not (tmp_path / "out").exists() and tree_state(root) == before

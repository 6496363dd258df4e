"""`inspect` on a twin recording and on one laid out as lerobot-record writes a real so101_follower's; the
dataset card; a push that cannot reach the Hub fails in one line and changes nothing."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from recordings import Episode, Recording, tree_state

from smolmem.curate.operations import inspect
from smolmem.curate.push import push_dataset, render_description
from smolmem.curate.store import open_dataset, open_meta
from smolmem.errors import SmolMemError

BIN = Path(sys.executable).parent


def test_a_twin_recording_has_no_problems(cue_dataset):
    report = inspect(cue_dataset.repo_id, cue_dataset.root)
    assert report.problems == []
    assert report.joint_units["convention"] == "degrees"
    assert [(c.role, c.confidence) for c in report.cameras] == [("top", "high"), ("wrist", "high")]


@pytest.mark.slow
def test_a_real_so101_follower_recording_at_640x480(recording):
    """Cameras `front` and `top` at 640x480 in AV1, degrees, and robot_type `so_follower`: what LeRobot 0.6.1's
    lerobot-record writes for `--robot.type=so101_follower` (the dataset takes the robot class's name)."""
    repo, root = recording(Recording(cameras={"front": (480, 640), "top": (480, 640)}, units="degrees",
                                     robot_type="so_follower",
                                     episodes=[Episode(frames=30), Episode(frames=30, task="")]))
    proc = subprocess.run([str(BIN / "smolmem"), "curate", "inspect", "--repo-id", repo, "--root", str(root), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    assert [(c["key"], c["width"], c["height"], c["codec"]) for c in report["cameras"]] == [
        ("observation.images.front", 640, 480, "av1"), ("observation.images.top", 640, 480, "av1")]
    assert report["joint_units"]["convention"] == "degrees" and report["robot_type"] == "so_follower"
    assert report["tasks"] == {"pick up the cube": 1, "": 1}
    assert any("placeholder" in p for p in report["problems"])
    proc = subprocess.run([str(BIN / "smolmem"), "curate", "validate", "--repo-id", repo, "--root", str(root)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "0 episodes with errors" in proc.stdout, proc.stdout + proc.stderr[-2000:]


def test_the_card_names_robot_cameras_tasks_and_curation_steps(recording, tmp_path):
    from smolmem.curate.operations import Target, rename_cameras

    repo, root = recording(Recording(cameras={"hand": (32, 32)}))
    rename_cameras(repo, root, Target(out_root=tmp_path / "renamed"))
    text = render_description(open_meta(repo, tmp_path / "renamed"))
    assert "`so101_follower`" in text and "`wrist` 32x32" in text and "pick up the cube (2 episodes)" in text
    assert "`cameras`: hand -> wrist" in text and "range_m100_100" in text


@pytest.mark.parametrize("offline", [True, False])
def test_a_push_that_cannot_reach_the_hub_is_one_line_and_changes_nothing(recording, monkeypatch, offline):
    repo, root = recording(Recording(cameras={"top": (32, 32)}))
    before = tree_state(root)
    if offline:
        monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    else:  # a real attempt, to a port where nothing listens
        monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
        monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
        monkeypatch.setenv("HF_TOKEN", "hf_test_token_not_real")
        import huggingface_hub.constants as c

        monkeypatch.setattr(c, "ENDPOINT", "http://127.0.0.1:9")
        monkeypatch.setattr(c, "HF_HUB_OFFLINE", False)
    with pytest.raises(SmolMemError) as err:
        push_dataset(open_dataset(repo, root))
    assert "\n" not in str(err.value) and "nothing" in str(err.value)
    assert tree_state(root) == before


def test_the_cli_says_where_a_result_must_go_in_one_line(recording):
    repo, root = recording(Recording(cameras={"hand": (32, 32)}))
    before = tree_state(root)
    proc = subprocess.run([str(BIN / "smolmem"), "curate", "cameras", "--repo-id", repo, "--root", str(root)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--out-root DIR" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([str(BIN / "smolmem"), "curate", "inspect", "--repo-id", repo, "--root", str(root / "nope")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "meta/info.json is missing" in proc.stderr
    assert tree_state(root) == before

"""Camera keys renamed on disk: inferred roles, explicit maps, the numbered form, clear refusals, and the
result reads the same frames under the new names."""

import json

import numpy as np
import pytest
from recordings import Recording, tree_state

from smolmem.curate.cameras import CameraRoles, plan_renames
from smolmem.curate.operations import Target, rename_cameras
from smolmem.errors import SmolMemError


@pytest.fixture(scope="module")
def roles():
    return CameraRoles.load()


@pytest.mark.parametrize("name,role,confidence", [
    ("wrist", "wrist", "high"), ("hand", "wrist", "high"), ("gripper", "wrist", "high"),
    ("cam_left_wrist", "wrist", "medium"), ("top", "top", "high"), ("overhead", "top", "high"),
    ("laptop", "front", "low"), ("phone", "front", "low"), ("Front-View", "front", "high"),
    ("camera2", "camera2", "high"),
])
def test_common_names_map_to_roles(roles, name, role, confidence):
    assert roles.infer(name)[:2] == (role, confidence)


def test_unknown_ambiguous_and_clashing_cameras_are_errors_that_say_how_to_map(roles):
    with pytest.raises(SmolMemError, match=r"'usb0' matches no role.*--map OLD=NEW"):
        plan_renames(["usb0", "wrist"], roles)
    with pytest.raises(SmolMemError, match="could be"):
        plan_renames(["top_wrist"], roles)
    with pytest.raises(SmolMemError, match="same name"):
        plan_renames(["hand", "gripper"], roles)
    with pytest.raises(SmolMemError, match="--accept-guesses"):
        plan_renames(["laptop"], roles)
    assert [p.new for p in plan_renames(["laptop"], roles, accept_guesses=True)] == ["front"]
    assert [p.new for p in plan_renames(["wrist", "laptop", "top"], roles, style="numbered", accept_guesses=True)] == [
        "camera3", "camera2", "camera1"]
    # SmolVLA's pretraining order (top, wrist, side), for a policy started from a SmolVLA checkpoint
    assert [p.new for p in plan_renames(["side", "wrist", "top"], roles, style="smolvla")] == [
        "camera3", "camera2", "camera1"]
    assert [p.new for p in plan_renames(["front", "wrist"], roles, style="smolvla")] == ["camera2", "camera1"]


def test_renamed_dataset_reads_the_same_frames_under_the_new_names(recording, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = recording(Recording(cameras={"laptop": (32, 48), "hand": (32, 48)}))
    before = tree_state(root)
    out = tmp_path / "renamed"
    plan = rename_cameras(repo, root, Target(out_root=out), explicit={"laptop": "front"})
    assert {(p.old, p.new) for p in plan} == {("laptop", "front"), ("hand", "wrist")}
    assert tree_state(root) == before  # the source is untouched
    old, new = LeRobotDataset(repo, root=root), LeRobotDataset(repo, root=out)
    assert new.meta.video_keys == ["observation.images.front", "observation.images.wrist"]
    for i in (0, len(new) - 1):
        np.testing.assert_array_equal(new[i]["observation.images.wrist"].numpy(), old[i]["observation.images.hand"].numpy())
        np.testing.assert_array_equal(new[i]["observation.images.front"].numpy(), old[i]["observation.images.laptop"].numpy())
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert "observation.images.front" in stats and "observation.images.laptop" not in stats
    assert not (out / "videos" / "observation.images.hand").exists()
    # the video files were linked, not rewritten
    src = next((root / "videos" / "observation.images.hand").rglob("*.mp4"))
    dst = next((out / "videos" / "observation.images.wrist").rglob("*.mp4"))
    assert src.stat().st_ino == dst.stat().st_ino


def test_dry_run_writes_nothing_and_in_place_swaps_atomically(recording):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = recording(Recording(cameras={"overhead": (32, 32)}))
    before = tree_state(root)
    rename_cameras(repo, root, Target(dry_run=True))
    assert tree_state(root) == before
    rename_cameras(repo, root, Target(in_place=True))
    assert LeRobotDataset(repo, root=root).meta.video_keys == ["observation.images.top"]
    assert not root.with_name(root.name + ".backup").exists()

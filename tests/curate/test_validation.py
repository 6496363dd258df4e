"""Every planted fault is found in the right episode, a repair removes exactly the faulty episodes, and the
repaired dataset reloads with its stats recomputed."""

import json

import numpy as np
from recordings import Episode, Recording, tree_state

from smolmem.curate.operations import Target, repair, validate

PLANTED = [Episode(), Episode(fault="nan"), Episode(fault="black"), Episode(fault="frozen"), Episode(fault="jump"),
           Episode(frames=12), Episode(fault="idle", frames=120), Episode()]
EXPECTED = {1: "nan", 2: "black_video", 3: "frozen_video", 4: "jump", 5: "short", 6: "idle"}


def test_each_planted_fault_is_found_and_a_repair_removes_the_faulty_episodes(recording, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = recording(Recording(episodes=PLANTED, cameras={"top": (32, 32), "wrist": (32, 32)}))
    report = validate(repo, root)
    found = {f.episode: f.kind for f in report.faults}
    assert found == EXPECTED, report.faults
    assert report.bad_episodes == [1, 2, 3, 5]
    assert report.video_frames_decoded == 2 * sum(e.frames for e in PLANTED) and report.decode_fps > 0
    assert {f.camera for f in report.faults if f.kind.endswith("video")} == {"top", "wrist"}
    before = tree_state(root)
    _, removed = repair(repo, root, Target(dry_run=True))
    assert removed == [1, 2, 3, 5] and tree_state(root) == before
    out = tmp_path / "repaired"
    _, removed = repair(repo, root, Target(out_root=out), also=("jump",))
    assert removed == [1, 2, 3, 4, 5] and tree_state(root) == before
    fixed = LeRobotDataset(repo, root=out)
    assert fixed.meta.total_episodes == 3 and len(fixed) == 40 + 120 + 40
    for i in range(0, len(fixed), 37):
        assert np.isfinite(fixed[i]["observation.state"].numpy()).all()
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert np.isfinite(stats["observation.state"]["mean"]).all()
    again = validate(repo, out)
    assert {f.kind for f in again.faults} == {"idle"}
    history = json.loads((out / "meta" / "smolmem_curation.json").read_text())
    assert history[-1]["operation"] == "repair" and "[1, 2, 3, 4, 5]" in history[-1]["detail"]


def test_a_twin_recording_is_clean(cue_dataset):
    report = validate(cue_dataset.repo_id, cue_dataset.root)
    assert report.bad_episodes == [] and report.video_frames_decoded > 0

"""Resampling by a whole ratio keeps recorded frames only, and lets a merge of two frame rates through."""

import numpy as np
import pytest
from recordings import Episode, Recording, tree_state

from smolmem.curate.merge import Source
from smolmem.curate.operations import Target, merge, resample
from smolmem.errors import SmolMemError


def test_every_other_frame_at_half_the_rate(recording, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = recording(Recording(cameras={"top": (32, 32)}, episodes=[Episode(frames=40), Episode(frames=31)]))
    before = tree_state(root)
    with pytest.raises(SmolMemError, match="whole ratios"):
        resample(repo, root, Target(out_root=tmp_path / "x"), 20)
    out = tmp_path / "half"
    assert resample(repo, root, Target(out_root=out), 15) == 20 + 16
    assert tree_state(root) == before
    src, half = LeRobotDataset(repo, root=root), LeRobotDataset(repo, root=out)
    assert half.meta.fps == 15 and half.meta.total_episodes == 2 and len(half) == 36
    for j, i in ((0, 0), (5, 10), (19, 38), (20, 40), (35, 70)):  # kept frames are recorded frames
        np.testing.assert_array_equal(half[j]["observation.state"].numpy(), src[i]["observation.state"].numpy())
        np.testing.assert_array_equal(half[j]["action"].numpy(), src[i]["action"].numpy())
        assert np.abs(half[j]["observation.images.top"].numpy() - src[i]["observation.images.top"].numpy()).mean() < 0.05
    assert half[5]["timestamp"].item() == pytest.approx(5 / 15)


def test_merge_resamples_the_faster_recording_when_asked(recording, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ra, a = recording(Recording(cameras={"top": (32, 32)}, units="degrees", fps=30), name="fast")
    rb, b = recording(Recording(cameras={"top": (32, 32)}, units="degrees", fps=15), name="slow")
    with pytest.raises(SmolMemError, match="--resample"):
        merge([Source(ra, a), Source(rb, b)], "local/m", tmp_path / "m")
    plans = merge([Source(ra, a), Source(rb, b)], "local/m", tmp_path / "m", resample=True)
    assert [p["resample_to"] for p in plans] == [15, None]
    ds = LeRobotDataset("local/m", root=tmp_path / "m")
    assert ds.meta.fps == 15 and ds.meta.total_episodes == 4 and len(ds) == 2 * 20 + 2 * 40

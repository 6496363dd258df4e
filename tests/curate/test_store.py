"""A curation killed at its worst moments leaves the source intact or restorable, never half-modified."""

import os
import subprocess
import sys
import textwrap

import pytest
from recordings import Recording, tree_state

from smolmem.curate.store import open_meta

KILLER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from smolmem.curate import cameras, operations

    stage = sys.argv[3]
    if stage == "while_writing":  # killed while the working copy is being changed
        real = cameras._rename_parquet_columns
        def dying(*a, **k):
            real(*a, **k)
            os.kill(os.getpid(), signal.SIGKILL)
        cameras._rename_parquet_columns = dying
    else:  # killed between the two renames of the in-place swap
        real_rename = Path.rename
        def dying_rename(self, target):
            out = real_rename(self, target)
            if str(target).endswith(".backup"):
                os.kill(os.getpid(), signal.SIGKILL)
            return out
        Path.rename = dying_rename
    operations.rename_cameras(sys.argv[1], Path(sys.argv[2]), operations.Target(in_place=True))
""")


@pytest.mark.parametrize("stage", ["while_writing", "between_renames"])
def test_a_killed_in_place_edit_leaves_the_source_whole(recording, stage):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo, root = recording(Recording(cameras={"hand": (32, 32)}))
    before = tree_state(root)
    proc = subprocess.run([sys.executable, "-c", KILLER, repo, str(root), stage], capture_output=True,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    if stage == "between_renames":
        assert not root.exists() and root.with_name(root.name + ".backup").is_dir()
    open_meta(repo, root)  # the next command that opens it restores it
    assert tree_state(root) == before
    assert not list(root.parent.glob("*.curating")) and not list(root.parent.glob("*.backup"))
    ds = LeRobotDataset(repo, root=root)
    assert ds.meta.video_keys == ["observation.images.hand"] and len(ds) == 80

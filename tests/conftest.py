"""Shared fixtures: a small recorded twin dataset, built once per test session."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent / "helpers"))  # policy_batches, cpu_reports


@pytest.fixture(scope="session")
def cue_dataset(tmp_path_factory):
    from smolmem.sim.record import RecordConfig, record_dataset

    root = tmp_path_factory.mktemp("datasets") / "cue"
    ds = record_dataset(RecordConfig(repo_id="local/cue", root=root, task="CueRecall", episodes=2, image_size=64))
    return ds

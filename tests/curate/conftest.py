"""Fixtures for the curation tests: hand-built recordings (recordings.py) in a test's own folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from recordings import CALIBRATION, Recording, build


@pytest.fixture
def recording(tmp_path):
    """build(Recording(...)) -> (repo_id, root)."""

    def make(rec: Recording | None = None, name: str = "real", repo_id: str | None = None):
        root = tmp_path / name
        repo = repo_id or f"local/{name}"
        build(root, rec or Recording(), repo)
        return repo, root

    return make


@pytest.fixture
def calibration_file(tmp_path) -> Path:
    path = tmp_path / "so101_follower_arm.json"
    path.write_text(json.dumps(CALIBRATION))
    return path

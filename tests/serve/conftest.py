"""Fixtures for the serving tests: a tiny SmolMem checkpoint with memory frames, a loaded engine, twins."""

from __future__ import annotations

from pathlib import Path

import pytest
from serve_helpers import lerobot_train


@pytest.fixture(scope="session")
def served_checkpoint(cue_dataset, tmp_path_factory) -> Path:
    """A SmolMem (tiny backbone, memory on, memory-only frames every 4 steps) trained for 2 steps."""
    return lerobot_train(cue_dataset, tmp_path_factory.mktemp("served") / "run", "--policy.type=smolmem",
                         "--policy.backbone=tiny", "--policy.chunk_size=10", "--policy.n_action_steps=10",
                         "--policy.memory_group_size=2", "--policy.observe_every=4", "--policy.use_world_model=false")


@pytest.fixture(scope="session")
def engine(served_checkpoint):
    from smolmem.serve.engine import PolicyEngine

    return PolicyEngine(str(served_checkpoint))


@pytest.fixture
def make_twin():
    """make_twin(seed) -> a connected so101_twin (CueRecall, 64 px); all are disconnected after the test."""
    from smolmem.lerobot_plugins.twin_robot import SO101Twin, SO101TwinConfig

    twins = []

    def make(seed: int = 0):
        twin = SO101Twin(SO101TwinConfig(task="CueRecall", image_size=64, seed=seed))
        twin.connect()
        twins.append(twin)
        return twin

    yield make
    for twin in twins:
        twin.disconnect()


@pytest.fixture
def server(engine):
    """A started server on a free loopback port (stopped after the test)."""
    from smolmem.serve.server import PolicyServer

    with PolicyServer(engine, port=0) as srv:
        yield srv


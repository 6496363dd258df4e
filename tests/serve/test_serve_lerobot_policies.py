"""LeRobot's own policy types serve too: an ACT checkpoint drives the twin through the server."""

from __future__ import annotations

from pathlib import Path

import pytest
from serve_helpers import lerobot_train

from smolmem.serve.control import ControlLoop, LoopConfig
from smolmem.serve.link import RemotePolicy


@pytest.fixture(scope="module")
def act_checkpoint(cue_dataset, tmp_path_factory) -> Path:
    return lerobot_train(cue_dataset, tmp_path_factory.mktemp("act") / "run", "--policy.type=act",
                         "--policy.pretrained_backbone_weights=null", "--policy.chunk_size=20",
                         "--policy.n_action_steps=20", "--policy.dim_model=64", "--policy.dim_feedforward=128",
                         "--policy.n_encoder_layers=1")


def test_an_act_checkpoint_drives_the_twin_through_the_server(act_checkpoint, make_twin):
    from smolmem.serve.engine import PolicyEngine
    from smolmem.serve.server import PolicyServer

    engine = PolicyEngine(str(act_checkpoint))
    assert engine.spec.policy_type == "act" and not engine.spec.memory and engine.spec.observe_every == 0
    with PolicyServer(engine, port=0) as server:
        policy = RemotePolicy(server.address, robot_type="so101_twin")
        twin = make_twin(7)
        result = ControlLoop(twin, policy, LoopConfig(mode="sync", realtime=False),
                             task=twin.task_instruction).run_episode(0, 7)
        policy.close()
    assert result.steps == 160 and result.chunks == 8 and result.memory_frames == 0
    assert result.success is not None

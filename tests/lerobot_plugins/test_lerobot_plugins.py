"""LeRobot finds and runs smolmem's plugin types with no extra flags: env, twin robots, expert teleop."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent


def _run(args, timeout=600, cwd=None):
    proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=cwd)
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-5000:])
    return proc


def test_plugins_are_discovered_by_distribution_name():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins as r; r();"
        "from lerobot.envs.configs import EnvConfig; from lerobot.robots.config import RobotConfig;"
        "from lerobot.configs.policies import PreTrainedConfig;"
        "from lerobot.teleoperators.config import TeleoperatorConfig;"
        "print(sorted({'smolmem'} & set(EnvConfig.get_known_choices())),"
        " sorted({'so101_twin','so100_twin'} & set(RobotConfig.get_known_choices())),"
        " sorted({'smolmem_expert'} & set(TeleoperatorConfig.get_known_choices())),"
        " 'smolmem' in PreTrainedConfig.get_known_choices())"
    )
    out = _run([sys.executable, "-c", code]).stdout
    assert "['smolmem'] ['so100_twin', 'so101_twin'] ['smolmem_expert'] True" in out


def test_twin_features_match_the_real_follower():
    from lerobot.robots.so_follower import SO101Follower, SOFollowerRobotConfig

    from smolmem.lerobot_plugins import SO101Twin, SO101TwinConfig

    real = SO101Follower(SOFollowerRobotConfig(port="/dev/null", id="t"))
    twin = SO101Twin(SO101TwinConfig(id="t", camera_names=[]))
    assert twin.action_features == real.action_features
    assert twin.observation_features == real.observation_features
    with_cams = SO101Twin(SO101TwinConfig(id="t2", image_size=64))
    assert with_cams.observation_features["top"] == (64, 64, 3)


def test_twin_robot_and_expert_teleop_in_process():
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    from smolmem.lerobot_plugins import SmolMemExpertConfig, SO100TwinConfig

    robot = make_robot_from_config(SO100TwinConfig(id="solo", task="CueRecall", image_size=64, seed=3))
    teleop = make_teleoperator_from_config(SmolMemExpertConfig())
    teleop.connect()
    robot.connect()
    obs = robot.get_observation()
    assert obs["top"].shape == (64, 64, 3) and "gripper.pos" in obs
    episodes_before = robot.episode_index
    for _ in range(robot.env.max_episode_steps):
        sent = robot.send_action(teleop.get_action())
        if robot.episode_index != episodes_before:
            break
    assert robot.episode_index == episodes_before + 1  # the expert finished the task; the twin began a new scene
    assert set(sent) == set(robot.action_features)
    robot.disconnect()
    teleop.disconnect()


def test_expert_teleop_without_twin_is_a_clear_error():
    from smolmem.errors import SmolMemError
    from smolmem.lerobot_plugins import SmolMemExpert, SmolMemExpertConfig

    teleop = SmolMemExpert(SmolMemExpertConfig(twin_id="nobody"))
    teleop.connect()
    with pytest.raises(SmolMemError, match="so101_twin"):
        teleop.get_action()


@pytest.mark.slow
def test_lerobot_record_with_twin_and_expert(tmp_path):
    root = tmp_path / "rec"
    _run([str(BIN / "lerobot-record"), "--robot.type=so101_twin", "--robot.task=PickPlace", "--robot.id=rec",
          "--robot.image_size=64", "--teleop.type=smolmem_expert", "--dataset.repo_id=local/rec",
          f"--dataset.root={root}", "--dataset.single_task=put the cube in the bowl", "--dataset.num_episodes=1",
          "--dataset.episode_time_s=3", "--dataset.reset_time_s=0", "--dataset.push_to_hub=false",
          "--dataset.no_stamp=true", "--play_sounds=false"], cwd=tmp_path)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/rec", root=root)
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames >= 60
    actions = np.stack(ds.hf_dataset.with_format("numpy")["action"])
    assert np.ptp(actions[:, 0]) > 2  # the expert moved the arm


@pytest.fixture(scope="module")
def act_checkpoint(cue_dataset, tmp_path_factory):
    """LeRobot's ACT trained for two steps on a twin dataset by `lerobot-train` itself."""
    out = tmp_path_factory.mktemp("act") / "run"
    _run([str(BIN / "lerobot-train"), "--policy.type=act", "--policy.pretrained_backbone_weights=null",
          "--policy.push_to_hub=false", "--policy.device=cpu", "--policy.chunk_size=10", "--policy.n_action_steps=10",
          "--policy.dim_model=64", "--policy.dim_feedforward=128", "--policy.n_encoder_layers=1",
          f"--dataset.repo_id={cue_dataset.repo_id}", f"--dataset.root={cue_dataset.root}", "--steps=2",
          "--batch_size=2", "--num_workers=0", f"--output_dir={out}", "--save_freq=2"], cwd=out.parent)
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file()
    return ckpt


@pytest.mark.slow
def test_lerobot_eval_in_the_twin(act_checkpoint, tmp_path):
    eval_out = tmp_path / "eval"
    _run([str(BIN / "lerobot-eval"), f"--policy.path={act_checkpoint}", "--env.type=smolmem",
          "--env.task=SO101CueRecall-v0", "--env.image_size=64", "--eval.n_episodes=1", "--eval.batch_size=1",
          "--policy.device=cpu", f"--output_dir={eval_out}"], cwd=tmp_path)
    info = json.loads((eval_out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    metrics = info["per_task"][0]["metrics"]
    assert len(metrics["successes"]) == 1
    # the twin's reward is 1 on success and 0 otherwise, so LeRobot's bookkeeping must agree with the env's
    assert info["overall"]["pc_success"] == 100.0 * bool(metrics["successes"][0])
    assert (metrics["max_rewards"][0] == 1.0) == bool(metrics["successes"][0])
    video = Path(metrics["video_paths"][0])
    assert video.is_file() and video.stat().st_size > 1000, "lerobot-eval rendered no video of the twin"


@pytest.mark.slow
def test_lerobot_rollout_drives_the_twin(act_checkpoint, tmp_path):
    proc = _run([str(BIN / "lerobot-rollout"), "--robot.type=so101_twin", "--robot.id=ro", "--robot.task=CueRecall",
                 "--robot.image_size=64", f"--policy.path={act_checkpoint}", "--policy.device=cpu", "--duration=2",
                 "--task=touch the spot that lit up", "--strategy.type=base"], cwd=tmp_path)
    assert "Rollout finished" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_lerobot_teleoperate_twin_with_expert(tmp_path):
    proc = _run([str(BIN / "lerobot-teleoperate"), "--robot.type=so100_twin", "--robot.id=tt",
                 "--robot.image_size=64", "--teleop.type=smolmem_expert", "--teleop_time_s=2", "--fps=30"], cwd=tmp_path)
    assert "Teleop loop time" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_lerobot_train_smolmem_then_eval_in_the_twin(cue_dataset, tmp_path):
    """`--policy.type=smolmem` is found by lerobot-train with no extra flags; its checkpoint runs in lerobot-eval.
    With the world model on (the default) and none trained, it refuses rather than fuse a random frozen one."""
    out = tmp_path / "smolmem"
    train = [str(BIN / "lerobot-train"), "--policy.type=smolmem", "--policy.backbone=tiny", "--policy.chunk_size=10",
             "--policy.n_action_steps=10", "--policy.memory_group_size=3", "--policy.memory_group_stride=2",
             "--policy.memory_dim=32", "--policy.push_to_hub=false", "--policy.device=cpu",
             f"--dataset.repo_id={cue_dataset.repo_id}", f"--dataset.root={cue_dataset.root}", "--steps=2",
             "--batch_size=2", "--num_workers=0", "--save_freq=2"]
    refused = subprocess.run([*train, f"--output_dir={tmp_path / 'refused'}"], capture_output=True, text=True,
                             timeout=600, cwd=tmp_path)
    assert refused.returncode != 0 and "none was trained: train both stages with `smolmem train`" in refused.stderr
    assert not (tmp_path / "refused" / "checkpoints").exists()
    _run([*train, "--policy.use_world_model=false", f"--output_dir={out}"], cwd=tmp_path)
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "smolmem"
    assert json.loads((ckpt / "train_config.json").read_text())["optimizer"]["type"] == "smolmem_adamw"
    # plain lerobot-train resumes it, SmolMem's optimizer config and state included
    _run([str(BIN / "lerobot-train"), f"--config_path={ckpt / 'train_config.json'}", "--resume=true", "--steps=4"],
         cwd=tmp_path)
    assert (out / "checkpoints" / "000004" / "pretrained_model").is_dir()
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    eval_out = tmp_path / "eval"
    _run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=smolmem", "--env.task=SO101CueRecall-v0",
          "--env.image_size=64", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
          f"--output_dir={eval_out}"], cwd=tmp_path)
    assert json.loads((eval_out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


@pytest.mark.slow
def test_smolmem_train_runs_both_stages(cue_dataset, tmp_path):
    """World model first (lerobot-train, stage 1), then the policy with it loaded and frozen (stage 2)."""
    out = tmp_path / "runs"
    _run([str(BIN / "smolmem"), "train", "--repo-id", cue_dataset.repo_id, "--root", str(cue_dataset.root),
          "--output-dir", str(out), "--backbone", "tiny", "--world-model-steps", "2", "--steps", "2", "--",
          "--batch_size=2", "--num_workers=0", "--policy.chunk_size=10", "--policy.n_action_steps=10",
          "--policy.memory_group_size=2", "--policy.memory_dim=32", "--policy.world_model_dim=32",
          "--policy.world_model_layers=1"], cwd=tmp_path)
    stage2 = json.loads((out / "policy" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert stage2["training_stage"] == "policy" and stage2["world_model_path"].endswith("pretrained_model")
    stage1 = json.loads((out / "world_model" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert stage1["training_stage"] == "world_model"

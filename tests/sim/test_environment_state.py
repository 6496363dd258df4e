"""The sim's privileged observation.environment_state: what the twins report, record and evaluate with, and the
policy that reads it only when asked to."""

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.utils.constants import OBS_ENV_STATE
from policy_batches import env_state_config, frame_batch, make_config, train_batch

from smolmem.errors import SmolMemError
from smolmem.schema import ENVIRONMENT_STATE_NAMES, OFF, environment_state_kind, environment_state_names
from smolmem.sim.env import TwinEnv

BIN = Path(sys.executable).parent


def test_pick_place_reports_the_named_cube_not_the_distractor_and_the_target():
    env = TwinEnv(task="PickPlace", image_size=64, environment_state="live")
    obs, _ = env.reset(seed=5)
    state = obs["environment_state"]
    assert state.shape == (len(ENVIRONMENT_STATE_NAMES),) and state.dtype == np.float32
    assert env.observation_space["environment_state"].contains(state)
    ex = env.episode.extras
    np.testing.assert_allclose(state[:2], ex["cube_xy"], atol=1e-4)
    np.testing.assert_allclose(state[3], ex["cube_yaw"], atol=1e-4)
    np.testing.assert_allclose(state[4:], ex["target_xy"], atol=1e-6)
    assert np.linalg.norm(state[:2] - env.data.body("distractor").xpos[:2]) > 0.05
    assert "environment_state" not in TwinEnv(task="PickPlace", image_size=64).reset(seed=5)[0]  # opt-in


def test_live_state_follows_the_object_and_layout_state_holds_the_first_frame():
    live = TwinEnv(task="Conveyor", image_size=64, environment_state="live")
    layout = TwinEnv(task="Conveyor", image_size=64, environment_state="layout")
    first = live.reset(seed=2)[0]["environment_state"]
    np.testing.assert_array_equal(layout.reset(seed=2)[0]["environment_state"], first)
    for _ in range(10):
        later = live.step(live.joint_positions())[0]["environment_state"]
        held = layout.step(layout.joint_positions())[0]["environment_state"]
    assert abs(later[1] - first[1]) > 1e-3  # the cube rides the belt
    np.testing.assert_allclose(later[4:], first[4:])  # the bowl stays
    np.testing.assert_array_equal(held, first)
    with pytest.raises(SmolMemError, match="must be one of"):
        TwinEnv(task="Conveyor", image_size=64, environment_state="true")
    env = TwinEnv(task="CueRecall", image_size=64, environment_state="live")
    for cue in range(3):
        state = env.reset(seed=1, options={"cue_index": cue})[0]["environment_state"]
        np.testing.assert_allclose(state[[0, 1]], env.episode.extras["spots"][cue], atol=1e-6)


def test_state_noise_is_a_per_episode_offset_that_leaves_the_layout_alone():
    exact = TwinEnv(task="PickPlace", image_size=64, environment_state="live")
    noisy = TwinEnv(task="PickPlace", image_size=64, environment_state="live", environment_state_noise=0.02)
    offsets = []
    for seed in range(20):
        obs_exact, _ = exact.reset(seed=seed)
        obs_noisy, _ = noisy.reset(seed=seed)
        np.testing.assert_array_equal(obs_exact["pixels"]["top"], obs_noisy["pixels"]["top"])  # the same layout
        offset = obs_noisy["environment_state"] - obs_exact["environment_state"]
        np.testing.assert_allclose(offset[[2, 3]], 0.0)  # height and yaw untouched
        step = [env.step(env.joint_positions())[0]["environment_state"] for env in (noisy, exact)]
        np.testing.assert_allclose(step[0] - step[1], offset, atol=1e-5)  # constant within the episode
        offsets.append(offset[[0, 1, 4, 5]])
    assert 0.01 < np.std(offsets) < 0.03  # about the asked 2 cm
    with pytest.raises(SmolMemError, match="needs environment_state='layout' or 'live'"):
        TwinEnv(task="PickPlace", image_size=64, environment_state_noise=0.01)


def test_the_policy_reads_the_state_only_when_asked_and_it_changes_the_actions(tmp_path, caplog):
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    torch.manual_seed(0)
    plain = SmolMemPolicy(env_state_config())
    assert OBS_ENV_STATE not in plain.config.input_features and not hasattr(plain.model, "env_state_in")
    # trained on a dataset that carries the state, a pixel-only policy says it ignores it
    from types import SimpleNamespace

    with caplog.at_level(logging.INFO, logger="smolmem.policy.dataset_fit"):
        SmolMemPolicy(env_state_config(), dataset_meta=SimpleNamespace(features={OBS_ENV_STATE: {}}))
    assert "this policy does not read it" in caplog.text
    plain.save_pretrained(tmp_path / "plain")
    from smolmem.evaluate.rollouts import EvalSpec, evaluate

    with pytest.raises(SmolMemError, match="applies to a checkpoint that reads"):
        evaluate(EvalSpec(policy_path=str(tmp_path / "plain"), task="SO101PickPlace-v0", environment_state_noise=0.01))
    torch.manual_seed(0)
    policy = SmolMemPolicy(env_state_config(use_environment_state=True))
    batch = train_batch(policy)
    batch[OBS_ENV_STATE] = torch.randn(2, 1, len(ENVIRONMENT_STATE_NAMES))
    loss, _ = policy.forward(batch)
    loss.backward()
    assert policy.model.env_state_in[0].weight.grad.abs().sum() > 0
    policy.eval()
    frame, noise = frame_batch(1), torch.randn(1, 10, 6)
    chunks = []
    for value in (0.0, 1.0):
        policy.reset()
        chunks.append(policy.predict_action_chunk({**frame, OBS_ENV_STATE: torch.full((1, 6), value)}, noise=noise))
    assert (chunks[0] - chunks[1]).abs().max() > 1e-4
    policy.save_pretrained(tmp_path / "env")
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "env").eval()
    assert OBS_ENV_STATE in loaded.config.input_features
    torch.testing.assert_close(loaded.predict_action_chunk({**frame, OBS_ENV_STATE: torch.ones(1, 6)}, noise=noise),
                               chunks[1])
    with pytest.raises(SmolMemError, match="environment_state=layout or live"):
        loaded.reset()
        loaded.predict_action_chunk(frame, noise=noise)


def test_training_noise_offsets_the_told_positions_per_sample_in_metres_and_never_at_inference():
    """--policy.environment_state_train_noise: a perception-like error, so a policy told the layout learns to
    bear one; in the batch's normalised units it is metres / the dataset's std, on (x, y) values only."""
    from types import SimpleNamespace

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    meta = SimpleNamespace(fps=30, features={OBS_ENV_STATE: {"names": environment_state_names("layout")}},
                           stats={OBS_ENV_STATE: {"std": np.array([0.05, 0.1, 1e-9, 0.3, 0.04, 0.08])}})
    policy = SmolMemPolicy(env_state_config(use_environment_state=True, environment_state_train_noise=0.01),
                           dataset_meta=meta)
    assert policy.config.environment_state_std == pytest.approx([0.05, 0.1, 0.0, 0.0, 0.04, 0.08])
    torch.manual_seed(0)
    told = torch.randn(3000, 2, 6)  # a batch of 3000 samples, groups of 2 frames
    enc = SimpleNamespace(cognitive=torch.zeros(1), env_state=None)
    policy.train()
    policy._attach_env_state(enc, {OBS_ENV_STATE: told})
    offset = enc.env_state.reshape(3000, 2, 6) - told
    torch.testing.assert_close(offset[:, 0], offset[:, 1])  # one draw per sample, held over its frames
    assert offset[:, 0, [2, 3]].abs().max() == 0  # height and yaw untouched
    expected = torch.tensor([0.01 / 0.05, 0.01 / 0.1, 0.01 / 0.04, 0.01 / 0.08])
    torch.testing.assert_close(offset[:, 0, [0, 1, 4, 5]].std(0), expected, rtol=0.05, atol=0.0)
    policy.eval()
    policy._attach_env_state(enc, {OBS_ENV_STATE: told})
    torch.testing.assert_close(enc.env_state, told.flatten(0, 1))
    with pytest.raises(SmolMemError, match="std"):  # made without the dataset's statistics
        bare = SmolMemPolicy(env_state_config(use_environment_state=True, environment_state_train_noise=0.01))
        bare.train()
        bare._attach_env_state(enc, {OBS_ENV_STATE: told})


def test_an_ignored_told_value_does_not_change_the_actions_in_training_or_at_inference(tmp_path):
    """--policy.environment_state_ignore=["object.yaw"]: the demo's PickPlace policy never reads the yaw its
    perception cannot see, so told and perceived layouts differ only where the perception errs."""
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    torch.manual_seed(0)
    policy = SmolMemPolicy(env_state_config(use_environment_state=True, environment_state_ignore=["object.yaw"]))
    yaw = ENVIRONMENT_STATE_NAMES.index("object.yaw")
    told = torch.randn(4, 1, 6)
    turned = told.clone()
    turned[..., yaw] += 3.0
    moved = told.clone()
    moved[..., 0] += 3.0
    from types import SimpleNamespace

    enc = SimpleNamespace(cognitive=torch.zeros(1), env_state=None)
    policy.train()
    policy._attach_env_state(enc, {OBS_ENV_STATE: turned})
    assert enc.env_state[:, yaw].abs().max() == 0  # held at the dataset's mean
    policy.save_pretrained(tmp_path / "p")
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "p").eval()
    assert loaded.config.environment_state_ignore == ["object.yaw"]
    frame, noise = frame_batch(1), torch.randn(1, 10, 6)

    def chunk(state):
        loaded.reset()
        return loaded.predict_action_chunk({**frame, OBS_ENV_STATE: state[:1, 0]}, noise=noise)

    torch.testing.assert_close(chunk(told), chunk(turned))
    assert (chunk(told) - chunk(moved)).abs().max() > 1e-4  # the rest is still read
    with pytest.raises(SmolMemError, match="unknown"):
        SmolMemPolicy(env_state_config(use_environment_state=True, environment_state_ignore=["object.roll"]))


def test_asking_for_the_state_without_it_in_the_dataset_is_a_clear_error():
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    with pytest.raises(ValueError, match="--environment-state"):
        SmolMemPolicy(make_config(use_environment_state=True))


def test_recording_with_the_state_and_resuming_without_it(tmp_path):
    from smolmem.sim.record import RecordConfig, record_dataset

    root = tmp_path / "pp"
    ds = record_dataset(RecordConfig(repo_id="local/pp_env", root=root, task="PickPlace", episodes=1, image_size=64,
                                     environment_state="live"))
    assert ds.meta.features[OBS_ENV_STATE]["names"] == environment_state_names("live")
    assert environment_state_kind(ds.meta.features[OBS_ENV_STATE]["names"]) == "live"
    env = TwinEnv(task="PickPlace", image_size=64)
    env.reset(seed=0)  # episode 0 is seed 0
    first, last = ds[0][OBS_ENV_STATE].numpy(), ds[ds.meta.total_frames - 1][OBS_ENV_STATE].numpy()
    np.testing.assert_allclose(first[:2], env.episode.extras["cube_xy"], atol=1e-4)
    np.testing.assert_allclose(last[:2], env.episode.extras["target_xy"], atol=0.035)  # the expert delivered it
    for other in (None, "layout"):
        with pytest.raises(SmolMemError, match="same --environment-state"):
            record_dataset(RecordConfig(repo_id="local/pp_env", root=root, task="PickPlace", episodes=2,
                                        image_size=64, resume=True, environment_state=other))


@pytest.mark.slow
def test_a_policy_trained_on_the_state_is_evaluated_with_it(tmp_path):
    """Record, lerobot-train, then `smolmem eval`: it turns the twin's state on by itself (the key is normalised
    and reaches the policy, or the rollout fails)."""
    from smolmem.evaluate.rollouts import EvalSpec, evaluate
    from smolmem.sim.record import RecordConfig, record_dataset

    ds = record_dataset(RecordConfig(repo_id="local/pp_env", root=tmp_path / "pp", task="PickPlace", episodes=1,
                                     image_size=64, environment_state="layout"))
    states = torch.stack([ds[i][OBS_ENV_STATE] for i in range(ds.meta.total_frames)])
    assert (states == states[0]).all()  # held from the first frame
    out = tmp_path / "run"
    proc = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=smolmem", "--policy.backbone=tiny",
                           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.use_memory=false",
                           "--policy.use_world_model=false", "--policy.use_environment_state=true",
                           "--policy.push_to_hub=false", "--policy.device=cpu", f"--dataset.repo_id={ds.repo_id}",
                           f"--dataset.root={ds.root}", "--steps=2", "--batch_size=2", "--num_workers=0",
                           f"--output_dir={out}", "--save_freq=2"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    steps = json.loads((ckpt / "policy_preprocessor.json").read_text())["steps"]
    normalizer = next(s["config"] for s in steps if s["registry_name"] == "normalizer_processor")
    assert OBS_ENV_STATE in normalizer["features"] and normalizer["norm_map"]["ENV"] == "MEAN_STD"
    info = evaluate(EvalSpec(policy_path=str(ckpt), task="SO101PickPlace-v0", episodes=1, videos=0, image_size=64))
    assert json.loads((ckpt / "config.json").read_text())["environment_state_kind"] == "layout"
    assert info["spec"]["environment_state"] == "layout" and len(info["per_episode"]) == 1
    with pytest.raises(SmolMemError, match="privileged observation.environment_state"):
        evaluate(EvalSpec(policy_path=str(ckpt), task="SO101PickPlace-v0", episodes=1, videos=0, image_size=64,
                          environment_state=OFF))
    noisy = evaluate(EvalSpec(policy_path=str(ckpt), task="SO101PickPlace-v0", episodes=1, videos=0, image_size=64,
                              environment_state_noise=0.01))
    assert noisy["spec"]["environment_state_noise"] == 0.01

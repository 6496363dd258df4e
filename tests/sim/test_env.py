"""The registered Gymnasium envs: spaces, seeding, the CueRecall property and bad parameters."""

import gymnasium as gym
import numpy as np
import pytest

import smolmem.sim  # noqa: F401
from smolmem.errors import SmolMemError
from smolmem.sim.env import CAMERAS, TwinEnv
from smolmem.sim.tasks import TASKS

ALL_IDS = [f"smolmem/{r}{t}-v0" for r in ("SO101", "SO100") for t in TASKS]


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_registered_env_observation_and_action(env_id):
    env = gym.make(env_id, image_size=64)
    obs, info = env.reset(seed=0)
    assert set(obs["pixels"]) == {"top", "wrist"}
    for img in obs["pixels"].values():
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.std() > 5  # a real rendered image
    assert obs["agent_pos"].dtype == np.float32 and obs["agent_pos"].shape == (6,)
    assert isinstance(env.unwrapped.task_description, str) and env.unwrapped.task_description
    assert env.unwrapped.task == env.unwrapped.task_description == info["task"]
    assert obs in env.observation_space
    obs2, reward, terminated, truncated, info = env.step(obs["agent_pos"])
    assert "is_success" in info
    env.close()


def test_resolution_option():
    env = TwinEnv("PickPlace", image_size=256, cameras=("top",))
    obs, _ = env.reset(seed=0)
    assert obs["pixels"]["top"].shape == (256, 256, 3)


def test_seeded_resets_are_reproducible_and_differ_between_seeds():
    env = TwinEnv("PickPlace", image_size=64)
    a, ia = env.reset(seed=3)
    b, ib = env.reset(seed=3)
    c, ic = env.reset(seed=4)
    np.testing.assert_array_equal(a["pixels"]["top"], b["pixels"]["top"])
    assert ia["task"] == ib["task"]
    assert not np.array_equal(a["pixels"]["top"], c["pixels"]["top"])


def test_domain_randomization_switch():
    on = TwinEnv("CueRecall", image_size=64, domain_randomization=True)
    off = TwinEnv("CueRecall", image_size=64, domain_randomization=False)
    lights_on = set()
    lights_off = set()
    for s in range(4):
        on.reset(seed=s)
        off.reset(seed=s)
        lights_on.add(tuple(np.round(on.model.light_dir[0], 4)))
        lights_off.add(tuple(np.round(off.model.light_dir[0], 4)))
    assert len(lights_on) == 4 and len(lights_off) == 1


def test_actions_move_the_arm_in_lerobot_degrees():
    env = TwinEnv("PickPlace", image_size=64, cameras=("top",))
    obs, _ = env.reset(seed=0)
    target = obs["agent_pos"].copy()
    target[0] += 20.0
    for _ in range(30):
        obs, *_ = env.step(target)
    assert obs["agent_pos"][0] == pytest.approx(target[0], abs=1.5)


def test_cue_recall_frames_identical_after_cue_whatever_the_cue():
    """After the cue, for the same seed and actions, every frame and joint reading is the same for all cues."""
    k = 3
    env = TwinEnv("CueRecall", image_size=64, num_spots=k, cue_steps=5, delay_steps=55)
    rng = np.random.default_rng(0)
    actions = [env.arm.to_lerobot(env.rest_q) + rng.normal(0, 5, 6).astype(np.float32) for _ in range(80)]
    runs = []
    for cue in range(k):
        obs, info = env.reset(seed=11, options={"cue_index": cue})
        frames = [obs]
        for a in actions:
            obs, *_ = env.step(a)
            frames.append(obs)
        runs.append(frames)
    assert set(runs[0][0]["pixels"]) == set(CAMERAS)  # every camera the twin has
    for t in range(len(runs[0])):
        for cam in CAMERAS:
            same = [np.array_equal(runs[0][t]["pixels"][cam], r[t]["pixels"][cam]) for r in runs[1:]]
            if t >= 5:
                assert all(same), f"frame {t} of the {cam} camera reveals the cue"
        same = [np.array_equal(runs[0][t]["pixels"]["top"], r[t]["pixels"]["top"]) for r in runs[1:]]
        same += [np.array_equal(runs[0][t]["agent_pos"], r[t]["agent_pos"]) for r in runs[1:]]
        if t < 5:
            assert not all(same[: k - 1]), f"cue invisible at frame {t}"
        else:
            assert all(same), f"frame {t} reveals the cue"


def test_cue_index_option_changes_nothing_else():
    env = TwinEnv("CueRecall", image_size=64)
    env.reset(seed=5, options={"cue_index": 0})
    spots0, instr0 = env.task_spec.spots.copy(), env.instruction
    env.reset(seed=5, options={"cue_index": 2})
    np.testing.assert_array_equal(spots0, env.task_spec.spots)
    assert instr0 == env.instruction and env.task_spec.cue_index == 2
    cues = set()
    for s in range(12):
        env.reset(seed=s)
        cues.add(env.task_spec.cue_index)
    assert cues == {0, 1, 2}  # drawn from the seed when not given


def test_cue_recall_holds_the_arm_until_release():
    env = TwinEnv("CueRecall", image_size=64, cameras=("top",), cue_steps=5, delay_steps=55)
    obs, _ = env.reset(seed=0)
    start = obs["agent_pos"].copy()
    push = start + np.array([30, 20, -20, 10, 40, 50], dtype=np.float32)
    for _ in range(60):
        obs, *_ = env.step(push)
    np.testing.assert_allclose(obs["agent_pos"], start, atol=0.5)
    for _ in range(20):
        obs, *_ = env.step(push)
    assert abs(obs["agent_pos"][0] - start[0]) > 10


@pytest.mark.parametrize("kwargs, message", [
    ({"num_spots": 1}, "at least 2 spots"),
    ({"cue_steps": 20, "delay_steps": 10}, "shorter than the cue"),
])
def test_cue_recall_bad_parameters(kwargs, message):
    with pytest.raises(SmolMemError, match=message):
        TwinEnv("CueRecall", **kwargs)


def test_bad_env_arguments():
    with pytest.raises(SmolMemError, match="unknown task"):
        TwinEnv("Stack")
    with pytest.raises(SmolMemError, match="do not exist"):
        TwinEnv("PickPlace", cameras=("front",))
    with pytest.raises(SmolMemError, match="image_size"):
        TwinEnv("PickPlace", image_size=100)
    with pytest.raises(SmolMemError, match="cue_index"):
        TwinEnv("CueRecall").reset(seed=0, options={"cue_index": 7})


def test_conveyor_cube_moves_at_constant_speed():
    env = TwinEnv("Conveyor", image_size=64, cameras=("top",))
    env.reset(seed=2)
    v = env.episode.extras["velocity"][1]
    y0 = env.data.xpos[env.task_spec.cube_body][1]
    for _ in range(30):
        env.step(env.arm.to_lerobot(env.rest_q))
    y1 = env.data.xpos[env.task_spec.cube_body][1]
    assert y1 - y0 == pytest.approx(v * 1.0, rel=0.05)


def test_vector_env_exposes_instruction_and_time_limit_as_lerobot_reads_them():
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("smolmem/SO100CueRecall-v0", image_size=64)] * 2)
    envs.reset(seed=0)
    assert all(isinstance(t, str) and "spot" in t for t in envs.call("task"))
    assert list(envs.call("task_description")) == list(envs.call("task"))
    assert envs.call("_max_episode_steps")[0] == 10 + 60 + 90
    envs.close()


def test_ctrl_c_inside_the_gl_binding_is_a_keyboard_interrupt(monkeypatch):
    import ctypes

    env = TwinEnv(task="CueRecall", image_size=64)
    env.reset(seed=0)

    def interrupted():  # what ctypes raises when SIGINT arrives during an EGL call (seen in a recording)
        raise ctypes.ArgumentError("argument 2: KeyboardInterrupt: ")

    monkeypatch.setattr(env._renderer, "render", interrupted)
    with pytest.raises(KeyboardInterrupt):
        env.render_camera("top")

    def broken():
        raise ctypes.ArgumentError("argument 1: TypeError: wrong type")

    monkeypatch.setattr(env._renderer, "render", broken)
    with pytest.raises(ctypes.ArgumentError):
        env.render_camera("top")
    env.close()


def test_the_language_probe_names_the_other_cube_in_the_same_scene():
    """`language_probe="other"`: the same pixels and layout, the instruction names the distractor's colour, and
    that cube is the one whose placing succeeds; "blank" gives no instruction; a task without probes refuses."""
    import mujoco

    from smolmem.sim.tasks.base import COLORS

    seen = {}
    for probe in (None, "other", "blank"):
        env = TwinEnv(task="PickPlace", image_size=64, cameras=("top",), environment_state="layout",
                      language_probe=probe)
        try:
            obs, _ = env.reset(seed=100003)
            task = env.task_spec
            distractor, cube = (_colour_name(env.model.geom_rgba[g, :3], COLORS)
                                for g in (task.distractor_geom, task.cube_geom))
            named = task.distractor_body if probe == "other" else task.cube_body
            np.testing.assert_allclose(obs["environment_state"][:2], env.data.xpos[named][:2], atol=1e-6)
            seen[probe] = (obs["pixels"]["top"].copy(), env.instruction, cube, distractor)
            # success is placing the named cube: put the other one on the goal and nothing succeeds
            other = task.cube_body if probe == "other" else task.distractor_body
            joint = "cube_joint" if other == task.cube_body else "distractor_joint"
            adr = env.model.joint(joint).qposadr[0]
            env.data.qpos[adr:adr + 3] = [*task.target_xy, 0.0125]
            mujoco.mj_forward(env.model, env.data)
            assert not task.evaluate(env.model, env.data, np.array([0.0, 0.0, 0.3]))[0]
        finally:
            env.close()
    pixels, instruction, cube, distractor = seen[None]
    assert cube in instruction and distractor not in instruction
    assert np.array_equal(seen["other"][0], pixels) and distractor in seen["other"][1] and cube not in seen["other"][1]
    assert np.array_equal(seen["blank"][0], pixels) and seen["blank"][1] == ""
    with pytest.raises(SmolMemError, match="no language probe"):
        TwinEnv(task="CueRecall", image_size=64, cameras=("top",), language_probe="other")


def _colour_name(rgb: np.ndarray, colours: dict) -> str:
    return min(colours, key=lambda k: float(np.abs(np.asarray(colours[k]) - rgb).sum()))

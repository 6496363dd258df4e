"""Every task's scripted expert succeeds on seeded episodes (the full 100-episode rates are a benchmark)."""

import gymnasium as gym
import pytest

import smolmem.sim  # noqa: F401
from smolmem.sim.experts import run_expert_episode


@pytest.mark.parametrize("robot", ["SO101", "SO100"])
@pytest.mark.parametrize("task", ["PickPlace", "CueRecall", "Conveyor"])
def test_expert_succeeds(robot, task):
    env = gym.make(f"smolmem/{robot}{task}-v0", image_size=64, cameras=("top",))
    wins = sum(run_expert_episode(env, seed=s) for s in range(10))
    env.close()
    assert wins >= 9, f"{robot} {task}: expert succeeded {wins}/10"


def test_cue_recall_expert_touches_the_cued_spot_for_every_cue():
    env = gym.make("smolmem/SO101CueRecall-v0", image_size=64, cameras=("top",), num_spots=4)
    for cue in range(4):
        assert run_expert_episode(env, seed=7, options={"cue_index": cue})


def test_wrong_spot_fails_the_episode():
    from smolmem.sim.env import TwinEnv
    from smolmem.sim.experts import CueRecallExpert

    env = TwinEnv("CueRecall", image_size=64, cameras=("top",))
    env.reset(seed=1, options={"cue_index": 0})
    env.episode.extras["cue_index"] = 2  # mislead the expert: it now goes to spot 2
    expert = CueRecallExpert(env)
    info = {}
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(expert.act())
    assert terminated and not info["is_success"]


@pytest.mark.parametrize("robot", ["so101", "so100"])
@pytest.mark.parametrize("shift_mm", [-4.0, 4.0])
def test_pick_place_expert_grasps_a_cube_it_locates_a_few_mm_and_degrees_off(robot, shift_mm):
    """Demonstrations a policy can imitate: the open jaws clear the cube with room to spare, so an imitation that
    is a few mm and degrees off still grasps (centred on the cube, the fixed jaw cleared it by 0.5 mm)."""
    import numpy as np

    from smolmem.sim.env import TwinEnv
    from smolmem.sim.experts import PickPlaceExpert

    env = TwinEnv("PickPlace", robot=robot, image_size=64, cameras=("top",))
    wins = 0
    for seed in range(3):
        env.reset(seed=seed)
        expert = PickPlaceExpert(env)
        heading = expert.grasp_heading(env.episode.extras["cube_yaw"])
        # mislead it along the jaws' closing direction, the way that lands a jaw on the cube
        env.episode.extras["cube_xy"] = env.episode.extras["cube_xy"] + shift_mm / 1000 * np.array(
            [np.cos(heading), np.sin(heading)])
        env.episode.extras["cube_yaw"] += np.radians(20)
        expert.reset()
        info, terminated, truncated = {}, False, False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(expert.act())
        wins += bool(info["is_success"])
    env.close()
    assert wins == 3, f"{robot}: grasped {wins}/3 with a {shift_mm} mm, 20 degree error"


@pytest.mark.parametrize("seed", [3, 4])  # a pad, a bowl
def test_a_cube_pushed_onto_the_goal_is_not_placed_one_lifted_onto_it_is(seed):
    """Success needs the named cube lifted off the table first: the pad has no collision, so a push would land it."""
    import numpy as np

    from smolmem.sim.env import TwinEnv
    from smolmem.sim.tasks.base import CUBE_HALF, set_free_pose

    env = TwinEnv("PickPlace", image_size=64, cameras=("top",))
    hold = env.joint_positions()  # the arm stays up at its start pose, far above the cube
    for lifted in (False, True):
        env.reset(seed=seed)
        goal = env.episode.extras["target_xy"]
        yaw = env.episode.extras["cube_yaw"]
        if lifted:
            set_free_pose(env.model, env.data, "cube_joint", [*env.episode.extras["cube_xy"], CUBE_HALF + 0.05], yaw)
            env.step(hold)  # in the air above where it lay
        # slid over the table onto the goal (the bowl's floor or the pad), at the height it rests at
        set_free_pose(env.model, env.data, "cube_joint", [*goal, CUBE_HALF + (0.004 if lifted else 0.0)], yaw)
        success = False
        for _ in range(30):
            _, _, terminated, _, info = env.step(hold)
            success = success or info["is_success"]
            if terminated:
                break
        assert success == lifted, f"lifted={lifted}: success={success}"
        assert np.linalg.norm(env.data.xpos[env.task_spec.named_body][:2] - goal) < 0.03
    env.close()


def test_a_failed_pick_place_says_how_it_failed():
    """Each way the named cube can end up off the goal gets its own outcome, reported when the episode ends."""
    import numpy as np

    from smolmem.sim.env import TwinEnv
    from smolmem.sim.tasks import pick_place as pp
    from smolmem.sim.tasks.base import CUBE_HALF, set_free_pose

    env = TwinEnv("PickPlace", image_size=64, cameras=("top",), max_episode_steps=40)

    def episode(jaw: float, drop_at=None, lift: str | None = "cube_joint") -> tuple[str, dict]:
        env.reset(seed=3)
        action = env.joint_positions()
        action[-1] = jaw  # the arm stays up at its start pose; the jaws shut (0) or open (50)
        for _ in range(10):
            env.step(action)
        if lift is not None:
            body = env.task_spec.cube_body if lift == "cube_joint" else env.task_spec.distractor_body
            xy = env.data.xpos[body][:2].copy() if drop_at is None else drop_at
            set_free_pose(env.model, env.data, lift, [*xy, CUBE_HALF + 0.05], env.episode.extras["cube_yaw"])
        truncated, info = False, {}
        while not truncated:
            _, _, terminated, truncated, info = env.step(action)
            assert not terminated
        return env.last_outcome, info

    assert episode(0.0, lift=None)[0] == pp.NOT_PICKED
    assert episode(0.0, lift="distractor_joint")[0] == pp.WRONG_CUBE
    outcome, info = episode(0.0)  # falls back where it lay, the shut jaws far above
    assert outcome == info["outcome"] == pp.SLIPPED
    assert episode(50.0)[0] == pp.RELEASED_EARLY
    goal = env.task_spec.target_xy
    assert episode(50.0, drop_at=goal + [0.05, 0.0])[0] == pp.BESIDE_GOAL
    assert env.task_spec.outcome(True, False) == pp.PLACED
    assert {pp.NOT_PICKED, pp.WRONG_CUBE, pp.SLIPPED, pp.RELEASED_EARLY, pp.BESIDE_GOAL} <= set(pp.OUTCOMES)
    assert np.linalg.norm(env.data.xpos[env.task_spec.named_body][:2] - goal) > 0.035  # it did land beside
    env.close()

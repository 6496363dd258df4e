"""Kinematic layout labels: what a recording of the arm alone says about where the object and the goal were."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smolmem.errors import SmolMemError
from smolmem.perception.kinematic import ArmKinematics, grip_events, kinematic_layout, write_kinematic_dataset


def test_grip_events_find_the_close_after_the_open_and_the_open_after_it():
    command = np.array([10] * 5 + [55] * 10 + [0] * 12 + [55] * 4, dtype=np.float32)
    events = grip_events(command)
    assert (events.grasp, events.release) == (15, 27)
    assert grip_events(np.array([10] * 5 + [55] * 10 + [0] * 12, dtype=np.float32)) is None  # never let go
    assert grip_events(np.full(30, 10.0)) is None  # never moved


def test_labels_from_the_joints_alone_match_where_the_expert_grasped_and_released():
    from smolmem.sim.env import TwinEnv
    from smolmem.sim.experts import OPEN_JAW_OFFSET, run_expert_episode

    env = TwinEnv(task="PickPlace", image_size=64, cameras=("top",), environment_state="layout")
    kinematics = ArmKinematics("so101")
    try:
        for seed in (100000, 100001):
            states, actions = [], []

            def keep(obs, action, _info, states=states, actions=actions):
                states.append(obs["agent_pos"])
                actions.append(action)

            assert run_expert_episode(env, seed, on_step=keep)
            truth = env._observation()["environment_state"]
            label = kinematic_layout(np.array(states), np.array(actions), kinematics)
            heading = np.array([math.cos(label[3]), math.sin(label[3])])
            # the jaws close OPEN_JAW_OFFSET short of the cube's centre, turned to its yaw; they open over the goal
            assert np.linalg.norm(label[:2] + OPEN_JAW_OFFSET * heading - truth[:2]) < 0.004
            assert abs(label[3] - truth[3]) < math.radians(1)
            assert np.linalg.norm(label[4:6] - truth[4:6]) < 0.004
            # the point between the open jaws, by the kinematics alone, is on the cube (a 2.5 cm cube: within 6 mm)
            grasp = grip_events(np.array(actions)[:, -1]).grasp
            ahead = kinematics.jaw_offset(np.array(states)[grasp])
            assert 0.008 < ahead < 0.02
            assert np.linalg.norm(label[:2] + ahead * heading - truth[:2]) < 0.006
    finally:
        env.close()


def test_a_labelled_copy_replaces_the_sims_state_and_leaves_the_source_alone(tmp_path):
    from smolmem.sim.record import RecordConfig, record_dataset

    source = record_dataset(RecordConfig(repo_id="local/pp", root=tmp_path / "pp", task="PickPlace", episodes=2,
                                         image_size=64, environment_state="layout"))
    before = (tmp_path / "pp" / "meta" / "info.json").read_text()
    out = write_kinematic_dataset(source, tmp_path / "pp_kin", "so101")
    names = out.meta.features["observation.environment_state"]["names"]
    assert len(out.meta.stats["observation.environment_state"]["std"]) == 6  # the policy normalises by them
    assert names == ["kinematic.object.x", "kinematic.object.y", "kinematic.object.z", "kinematic.object.yaw",
                     "kinematic.goal.x", "kinematic.goal.y"]
    cols = out.hf_dataset.with_format("numpy", columns=["episode_index", "observation.environment_state"])[:]
    for ep in (0, 1):
        rows = cols["observation.environment_state"][cols["episode_index"] == ep]
        assert np.ptp(rows, axis=0).max() == 0  # one layout per episode, on every frame
    sim = source.hf_dataset.with_format("numpy", columns=["observation.environment_state"])[:]
    assert not np.allclose(cols["observation.environment_state"][0], sim["observation.environment_state"][0])
    assert (tmp_path / "pp" / "meta" / "info.json").read_text() == before
    with pytest.raises(SmolMemError, match="exists"):
        write_kinematic_dataset(source, tmp_path / "pp_kin", "so101")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".pp_kin")]  # no work folder left behind


def _perception(tmp_path, size=64):
    import torch

    from smolmem.perception.model import PAD, UNK, LayoutPerception, LayoutPerceptionConfig

    torch.manual_seed(0)
    model = LayoutPerception(LayoutPerceptionConfig(cameras=["top", "wrist"], image_size=size, channels=8, keypoints=2,
                                                    vocab=[PAD, UNK, "red", "cube"], yaw_crops={},
                                                    target_mean=[0.2, 0.0, 0.01, 0.0, 1.0, 0.2, 0.1],
                                                    target_std=[0.05] * 7))
    return model.save(tmp_path / "perception")


def _policy_with_perception(tmp_path):
    from types import SimpleNamespace

    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from policy_batches import make_config

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    config = make_config(use_environment_state=True, use_memory=False, use_world_model=False,
                         layout_perception_path=str(_perception(tmp_path)))
    config.input_features["observation.environment_state"] = PolicyFeature(FeatureType.ENV, (6,))
    meta = SimpleNamespace(fps=30, features={"observation.environment_state": {"names": [
        f"kinematic.{n}" for n in ("object.x", "object.y", "object.z", "object.yaw", "goal.x", "goal.y")]}},
        stats={"observation.environment_state": {"mean": torch.tensor([0.2, 0.0, 0.01, 0.0, 0.2, 0.1]),
                                                 "std": torch.tensor([0.05, 0.08, 1e-3, 0.3, 0.05, 0.08])}})
    torch.manual_seed(0)
    return SmolMemPolicy(config, dataset_meta=meta)


def test_one_checkpoint_perceives_the_layout_when_no_one_tells_it(tmp_path):

    import torch
    from policy_batches import frame_batch

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    policy = _policy_with_perception(tmp_path).eval()
    assert policy.config.environment_state_kind == "kinematic" and policy.config.layout_perception
    batch = {**frame_batch(), "task": ["put the red cube in the bowl"]}
    noise = torch.randn(1, 10, 6)
    seen = policy.predict_action_chunk(batch, noise=noise)
    layout = policy._layout.clone()
    # what it perceived is exactly what the perception predicts, normalised with the training data's statistics
    raw = policy.perceived_layout.perception.predict(
        {c: (batch[f"observation.images.{c}"][0].permute(1, 2, 0).numpy() * 255).astype("uint8") for c in
         ("top", "wrist")}, batch["task"][0])
    stats = policy.perceived_layout
    torch.testing.assert_close(layout[0] * (stats.state_std + 1e-8) + stats.state_mean, torch.from_numpy(raw),
                               atol=2e-2, rtol=0)  # uint8 round trip of the images
    policy.reset()
    told = policy.predict_action_chunk({**batch, "observation.environment_state": layout + 3.0}, noise=noise)
    assert not torch.allclose(seen, told)  # the layout token reaches the actions
    assert policy._layout is None  # told, it perceives nothing
    # held for the episode: later frames do not re-perceive; reset() forgets it
    policy._layout = layout + 1.0
    policy._step += 1
    policy.observe({**frame_batch(seed=1), "task": batch["task"]})
    torch.testing.assert_close(policy._observed[1].env_state, layout + 1.0)
    policy.reset()
    assert policy._layout is None

    policy.save_pretrained(tmp_path / "ckpt")
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.layout_perception == policy.config.layout_perception
    loaded.reset()
    policy.reset()
    torch.testing.assert_close(loaded.predict_action_chunk(batch, noise=noise), policy.predict_action_chunk(
        batch, noise=noise))
    torch.testing.assert_close(loaded._layout, policy._layout)
    # the folder it was first read from is no longer needed
    import shutil

    shutil.rmtree(tmp_path / "perception")
    SmolMemPolicy.from_pretrained(tmp_path / "ckpt")


def test_perceiving_needs_the_cameras_and_the_instruction(tmp_path):

    from policy_batches import frame_batch

    policy = _policy_with_perception(tmp_path).eval()
    with pytest.raises(SmolMemError, match="instruction"):
        policy.predict_action_chunk(frame_batch())
    batch = {**frame_batch(), "task": ["red cube"]}
    batch.pop("observation.images.wrist")
    with pytest.raises(SmolMemError, match="wrist"):
        policy.predict_action_chunk(batch)


def test_the_calibrated_cameras_rays_invert_its_projection_and_a_shift_moves_image_and_labels_together():
    import torch

    from smolmem.perception.data import project
    from smolmem.perception.model import PAD, TARGET_NAMES, UNK, LayoutPerception, LayoutPerceptionConfig, ray_plane_xy
    from smolmem.perception.train import camera_model, shift_calibrated

    camera = camera_model("so101", "top")
    kinematics = ArmKinematics("so101")
    kinematics.pose(np.zeros(6))
    world = np.array([[0.22, -0.08, 0.014], [0.15, 0.1, 0.014], [0.3, 0.02, 0.014]])
    uv = project(kinematics.model, kinematics.data, kinematics.handles.cameras["top"], world)
    back = ray_plane_xy(torch.from_numpy(uv).float(), camera, 0.014).numpy()
    np.testing.assert_allclose(back, world[:, :2], atol=1e-5)
    with pytest.raises(SmolMemError, match="fixed camera"):
        camera_model("so101", "wrist")

    size = 64
    config = LayoutPerceptionConfig(cameras=["top"], image_size=size, channels=8, keypoints=2, vocab=[PAD, UNK],
                                    yaw_crops={}, calibrated=camera, plane_z=[0.014, 0.0],
                                    target_mean=[0.2, 0.0, 0.014, 0.0, 1.0, 0.2, 0.0], target_std=[0.05] * 7)
    model = LayoutPerception(config)
    points = torch.tensor([[[-0.2, 0.1], [0.3, -0.3]]])  # (1 sample, object and goal, uv)
    image = torch.zeros(1, 3, size, size)
    col, row = ((points[0, 0] + 1) * size / 2 - 0.5).round().long().tolist()
    image[0, :, row, col] = 1.0
    targets = torch.zeros(1, len(TARGET_NAMES))
    shifted, moved, new_targets, _ = shift_calibrated(model, {"top": image}, {"top": points}, targets, None, 6,
                                                      np.random.default_rng(3))
    delta = ((moved["top"] - points) * size / 2).round()
    assert delta.abs().max() > 0 and torch.equal(delta[0, 0], delta[0, 1])  # one shift for the whole image
    dx, dy = delta[0, 0].long().tolist()
    assert shifted["top"][0, 0, row + dy, col + dx] == 1.0  # the content moved with its label
    i = TARGET_NAMES.index("object.x")
    xy = new_targets[0, i:i + 2] * model.std[i:i + 2] + model.mean[i:i + 2]
    torch.testing.assert_close(xy, ray_plane_xy(moved["top"][:, 0], camera, 0.014)[0])

    # relocation: the object's patch alone moves to a new spot on the table, clear of the goal, its label with it
    from smolmem.perception.train import relocate_object

    image = torch.rand(1, 3, size, size) * 0.1
    image[0, :, row - 1:row + 2, col - 1:col + 2] = 1.0  # a 3-pixel cube
    far = image[0, :, 50, 50].clone()  # a pixel far from both patches
    placed, where, new_targets, centres = relocate_object(model, {"top": image}, {"top": points}, targets,
                                                          {"top": points[:, 0].clone()}, 1.0, 5, (8, 8, 40, 40),
                                                          np.random.default_rng(0))
    step = ((where["top"][0, 0] - points[0, 0]) * size / 2).round().long()
    assert step.abs().max() > 2 and torch.equal(where["top"][0, 1], points[0, 1])  # the goal stays
    nx, ny = col + int(step[0]), row + int(step[1])
    assert 8 <= nx <= 40 and 8 <= ny <= 40
    assert torch.equal(placed["top"][0, :, ny - 1:ny + 2, nx - 1:nx + 2], torch.ones(3, 3, 3))
    assert placed["top"][0, :, row - 1:row + 2, col - 1:col + 2].max() < 1.0  # table where the cube was
    torch.testing.assert_close(placed["top"][0, :, 50, 50], far)
    torch.testing.assert_close(centres["top"], where["top"][:, 0])
    xy = new_targets[0, i:i + 2] * model.std[i:i + 2] + model.mean[i:i + 2]
    torch.testing.assert_close(xy, ray_plane_xy(where["top"][:, 0], camera, 0.014)[0])
    # told that the object sits 1 cm ahead of the grasp point, the labels it moves are the grasp point's
    model.config.object_ahead = 0.01
    targets = torch.zeros(1, len(TARGET_NAMES))
    targets[0, TARGET_NAMES.index("object.cos4yaw")] = (1.0 - model.mean[4]) / model.std[4]  # yaw 0: heading +x
    _, where, new_targets, _ = relocate_object(model, {"top": image}, {"top": points}, targets, None, 1.0, 5,
                                               (8, 8, 40, 40), np.random.default_rng(0))
    xy = new_targets[0, i:i + 2] * model.std[i:i + 2] + model.mean[i:i + 2]
    torch.testing.assert_close(xy, ray_plane_xy(where["top"][:, 0], camera, 0.014)[0] - torch.tensor([0.01, 0.0]))
    model.config.object_ahead = 0.0
    unchanged, same, _, _ = relocate_object(model, {"top": image}, {"top": points}, targets, None, 0.0, 5,
                                            (8, 8, 40, 40), np.random.default_rng(0))
    assert torch.equal(unchanged["top"], image) and torch.equal(same["top"], points)


@pytest.mark.slow
def test_record_label_train_attach_then_lerobot_eval_runs_the_one_checkpoint_on_pixels(tmp_path):
    """The whole real-arm route at toy scale: a recording without any sim state, labelled by its own kinematics, a
    perception and a policy trained on it, joined in one checkpoint that plain lerobot-eval runs on a twin that
    renders only pixels."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from smolmem.sim.record import RecordConfig, record_dataset

    bin_dir = Path(sys.executable).parent
    ds = record_dataset(RecordConfig(repo_id="local/pp_real", root=tmp_path / "pp", task="PickPlace", episodes=2,
                                     image_size=64))
    assert "observation.environment_state" not in ds.meta.features

    def run(*cmd):
        proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, cwd=tmp_path)
        assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
        return proc

    run(bin_dir / "smolmem", "perception", "label", "--repo-id", ds.repo_id, "--root", ds.root, "--out-root",
        tmp_path / "pp_kin")
    run(bin_dir / "smolmem", "perception", "train", "--dataset-root", tmp_path / "pp_kin", "--calibrated",
        "--image-size", "64", "--steps", "2", "--batch-size", "2", "--frames-per-episode", "2", "--output",
        tmp_path / "perception")
    out = tmp_path / "run"
    run(bin_dir / "lerobot-train", "--policy.type=smolmem", "--policy.backbone=tiny", "--policy.chunk_size=10",
        "--policy.n_action_steps=10", "--policy.use_memory=false", "--policy.use_world_model=false",
        "--policy.use_environment_state=true", "--policy.push_to_hub=false", "--policy.device=cpu",
        "--dataset.repo_id=local/pp_real_kinematic", f"--dataset.root={tmp_path / 'pp_kin'}", "--steps=2",
        "--batch_size=2", "--num_workers=0", f"--output_dir={out}", "--save_freq=2")
    policy = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((policy / "config.json").read_text())["environment_state_kind"] == "kinematic"
    run(bin_dir / "smolmem", "perception", "attach", "--policy", policy, "--perception", tmp_path / "perception" /
        "model", "--output", tmp_path / "seeing")
    with pytest.raises(AssertionError, match="exists"):
        run(bin_dir / "smolmem", "perception", "attach", "--policy", policy, "--perception", tmp_path /
            "perception" / "model", "--output", tmp_path / "seeing")
    # the chosen default reads the top image nine times, shifted; the checkpoint carries the setting
    trained = json.loads((tmp_path / "perception" / "model" / "config.json").read_text())
    assert trained["test_shift_px"] == 1 and trained["stem_pool"] == {"wrist": 4}  # the wrist stem at 1/4 resolution
    # the windows are set for 128-px cameras: at 64 px they cover the same table with half the pixels
    assert (trained["locate_px"], trained["yaw_crops"], trained["max_reference_px"]) == (12, {"top": 8}, 4.0)
    settings = json.loads((tmp_path / "seeing" / "config.json").read_text())["layout_perception"]
    assert json.loads(settings)["test_shift_px"] == 1
    run(bin_dir / "lerobot-eval", f"--policy.path={tmp_path / 'seeing'}", "--env.type=smolmem",
        "--env.task=SO101PickPlace-v0", "--env.image_size=64", "--eval.n_episodes=1", "--eval.batch_size=1",
        "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}")
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
    # and plain lerobot-rollout drives the twin robot with it, as it would a real arm (pixels and joints only)
    proc = run(bin_dir / "lerobot-rollout", "--robot.type=so101_twin", "--robot.id=seeing", "--robot.task=PickPlace",
               "--robot.image_size=64", f"--policy.path={tmp_path / 'seeing'}", "--policy.device=cpu",
               "--duration=2", "--task=put the red cube in the bowl", "--strategy.type=base")
    assert "Rollout finished" in proc.stdout + proc.stderr
    # smolmem's own evaluation gives it pixels only, too: it asks the twin for no environment state
    from smolmem.evaluate.rollouts import EvalSpec, evaluate

    info = evaluate(EvalSpec(policy_path=str(tmp_path / "seeing"), task="SO101PickPlace-v0", episodes=1, videos=0,
                             image_size=64, workers=1))
    assert info["spec"]["environment_state"] is None and len(info["per_episode"]) == 1


def _tool_corrected_perception(size: int):
    """An untrained 64-px perception of the twin's calibrated top camera that corrects it by the arm's tool."""
    from smolmem.perception.model import PAD, UNK, LayoutPerception, LayoutPerceptionConfig
    from smolmem.perception.train import camera_model

    config = LayoutPerceptionConfig(cameras=["top"], image_size=size, channels=8, keypoints=3, vocab=[PAD, UNK],
                                    yaw_crops={}, calibrated=camera_model("so101", "top"), plane_z=[0.014, 0.0],
                                    reference_uv=[0.0, -0.5], max_reference_px=8.0)
    return LayoutPerception(config), config


def test_the_arm_in_the_image_corrects_a_camera_knocked_off_its_calibration():
    """Keypoint 2 finds the arm's tool; where the calibration puts it at the start pose is known, so a camera
    that has moved shows as the tool's offset, and the object's and goal's points move back by it (too far an
    offset means the arm is not in its start pose: nothing moves)."""
    import torch

    from smolmem.perception.model import LayoutPerception, LayoutPerceptionConfig, grid_coordinates

    size = 64
    model, config = _tool_corrected_perception(size)
    cells = grid_coordinates(16)

    def maps_with_tool_at(col: int, row: int) -> torch.Tensor:
        maps = torch.full((1, 3, 16, 16), -30.0)
        maps[0, :2, 8, 8] = 30.0  # object and goal
        maps[0, 2, row, col] = 30.0
        return maps

    col, row = int((cells - 0.0).abs().argmin()), int((cells + 0.5).abs().argmin())
    maps = maps_with_tool_at(col + 1, row)  # a few pixels off where the calibration puts the tool
    offset = model.camera_offset(maps)
    expected = torch.tensor([[cells[col + 1] - 0.0, cells[row] + 0.5]])
    torch.testing.assert_close(offset, expected)
    out = model._place_by_geometry(torch.zeros(1, 7), maps)
    plain = LayoutPerception(LayoutPerceptionConfig(**{**config.__dict__, "reference_uv": None}))
    moved = out[0, 0:2] * model.std[0:2] + model.mean[0:2]
    still = plain._place_by_geometry(torch.zeros(1, 7), maps)[0, 0:2] * model.std[0:2] + model.mean[0:2]
    assert (moved - still).norm() > 0.005  # the object moved back by the camera's offset, ~1.8 cm of table a cell
    far = model.camera_offset(maps_with_tool_at(col + 3, row))  # 10 px off: not the start pose
    assert torch.equal(far, torch.zeros(1, 2))


def test_reading_a_shifted_image_puts_the_object_where_the_unshifted_one_does():
    """Test-time shifts: the image moved by whole pixels, its points moved back by as much, so every reading
    estimates the same place (the camera's offset the arm shows is not taken for a camera that moved)."""
    import torch

    from smolmem.perception.model import grid_coordinates, shift_image

    image = torch.zeros(1, 3, 8, 8)
    image[0, :, 2, 3] = 1.0
    moved = shift_image(image, 2, -1)  # right by 2, up by 1
    assert moved[0, 0, 1, 5] == 1.0 and moved.sum() == 3.0 and torch.equal(shift_image(image, 0, 0), image)

    size = 64
    model, config = _tool_corrected_perception(size)
    cells = grid_coordinates(16)
    col, row = int(cells.abs().argmin()), int((cells + 0.5).abs().argmin())

    def maps_moved_by(cells_right: int) -> torch.Tensor:
        maps = torch.full((1, 3, 16, 16), -30.0)
        maps[0, 0, 8, 6 + cells_right] = 30.0
        maps[0, 1, 4, 9 + cells_right] = 30.0
        maps[0, 2, row, col + 1 + cells_right] = 30.0  # the tool a few pixels off its calibrated place
        return maps

    still = model._place_by_geometry(torch.zeros(1, 7), maps_moved_by(0))
    two_cells = torch.tensor([[8 * 2 / size, 0.0]])  # 8 pixels of a 64-pixel image
    shifted = model._place_by_geometry(torch.zeros(1, 7), maps_moved_by(2), shift=two_cells)
    torch.testing.assert_close(shifted, still)
    # unaccounted for, the move puts the tool 12 px off: read as the arm out of its start pose, nothing corrected
    assert (model._place_by_geometry(torch.zeros(1, 7), maps_moved_by(2)) - still).abs().max() > 0.05

    ids, lengths = model.batch_tokens(["pick"])
    images = {"top": torch.rand(1, 3, size, size)}
    with torch.no_grad():
        torch.testing.assert_close(model.averaged(images, ids, lengths), model(images, ids, lengths))
        model.config.test_shift_px = 2
        readings = [model({"top": shift_image(images["top"], dx, dy)}, ids, lengths,
                          shift=torch.tensor([[dx * 2 / size, dy * 2 / size]]))
                    for dy in (-2, 0, 2) for dx in (-2, 0, 2)]
        torch.testing.assert_close(model.averaged(images, ids, lengths), torch.stack(readings).mean(0))

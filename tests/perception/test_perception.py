"""The layout perception: it learns where things are from twin renders, saves and loads without pickle, and
replaces the sim's layout in the twin (and in `smolmem eval`) when asked to."""

import json
import logging
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from smolmem.errors import SmolMemError
from smolmem.perception import LayoutPerception, LayoutPerceptionConfig
from smolmem.perception.data import render_layouts
from smolmem.perception.model import PAD, UNK, decode_targets, encode_targets, position_error_cm, words
from smolmem.perception.train import PerceptionTrainSpec, train_layout_perception
from smolmem.sim.env import TwinEnv

BIN = Path(sys.executable).parent
TRAIN_STEPS = 300


def small_perception(image_size: int = 64, cameras=("top",)) -> LayoutPerception:
    frames = render_layouts("PickPlace", "so101", list(range(10)), list(cameras), image_size, progress=False)
    vocab = [PAD, UNK, *sorted({w for s in frames.instructions for w in words(s)})]
    torch.manual_seed(0)
    model = LayoutPerception(LayoutPerceptionConfig(cameras=list(cameras), image_size=image_size, channels=8,
                                                    keypoints=4, vocab=vocab,
                                                    target_mean=encode_targets(frames.states).mean(0).tolist()))
    for p in model.stems.parameters():  # FiLM starts at zero; make the instruction matter from the start
        torch.nn.init.normal_(p, std=0.3)
    return model


def test_targets_round_trip_and_yaw_errors_wrap_at_the_cubes_symmetry():
    state = np.array([[0.2, -0.1, 0.0125, 0.7, 0.15, 0.05], [0.1, 0.1, 0.0125, -0.7, 0.2, -0.1]], np.float32)
    np.testing.assert_allclose(decode_targets(encode_targets(state)), state, atol=1e-6)
    turned = state.copy()
    turned[:, 3] -= np.pi / 2  # a quarter turn looks the same
    assert position_error_cm(turned, state)["object_yaw_deg"] < 1e-3
    moved = state.copy()
    moved[:, 0] += 0.01
    err = position_error_cm(moved, state)
    assert err["object_x_cm"] == pytest.approx(1.0, abs=1e-4) and err["goal_xy_cm"] == 0


def test_save_load_predicts_the_same_and_leaves_no_partial_folder(tmp_path):
    model = small_perception()
    frames = render_layouts("PickPlace", "so101", [3, 4], ["top"], 64, progress=False)
    before = [model.predict({"top": frames.images["top"][i]}, frames.instructions[i]) for i in range(2)]
    assert not np.allclose(before[0], before[1])  # it reads the image
    model.save(tmp_path / "model")
    model.save(tmp_path / "model")  # replacing a saved model
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    assert sorted(p.name for p in (tmp_path / "model").iterdir()) == ["config.json", "model.safetensors"]
    loaded = LayoutPerception.load(tmp_path / "model")
    for i in range(2):
        np.testing.assert_allclose(loaded.predict({"top": frames.images["top"][i]}, frames.instructions[i]),
                                   before[i], atol=1e-6)
    swapped = frames.instructions[0].replace("cube", "X").replace("block", "X")
    assert not np.allclose(loaded.predict({"top": frames.images["top"][0]}, swapped), before[0])  # and the words
    with pytest.raises(SmolMemError, match="trained on 64-pixel"):
        loaded.predict({"top": np.zeros((128, 128, 3), np.uint8)}, frames.instructions[0])
    with pytest.raises(SmolMemError, match="reads camera"):
        loaded.predict({"wrist": frames.images["top"][0]}, frames.instructions[0])
    with pytest.raises(SmolMemError, match="is not a layout perception"):
        LayoutPerception.load(tmp_path)
    weights = tmp_path / "model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])  # a truncated download
    with pytest.raises(SmolMemError, match="cannot be loaded"):
        LayoutPerception.load(tmp_path / "model")


def test_the_twin_reads_the_layout_from_the_perception_not_the_simulator(tmp_path):
    from smolmem.lerobot_plugins.env_config import SmolMemEnvConfig
    from smolmem.perception.twin import PerceivedLayoutEnv

    model = small_perception()
    model.save(tmp_path / "model")
    truth = TwinEnv(task="PickPlace", image_size=64, environment_state="layout")
    seen = PerceivedLayoutEnv(TwinEnv(task="PickPlace", image_size=64, environment_state="layout"), tmp_path / "model")
    obs_truth, _ = truth.reset(seed=7)
    obs_seen, _ = seen.reset(seed=7)
    np.testing.assert_array_equal(obs_truth["pixels"]["top"], obs_seen["pixels"]["top"])  # the same episode
    expected = model.predict({"top": obs_seen["pixels"]["top"]}, seen.unwrapped.instruction)
    np.testing.assert_allclose(obs_seen["environment_state"], expected, atol=1e-6)
    assert not np.allclose(obs_seen["environment_state"], obs_truth["environment_state"])
    for _ in range(3):
        held = seen.step(seen.unwrapped.joint_positions())[0]["environment_state"]
    np.testing.assert_array_equal(held, obs_seen["environment_state"])  # held, like the sim's layout
    with pytest.raises(SmolMemError, match="needs environment_state='layout'"):
        PerceivedLayoutEnv(TwinEnv(task="PickPlace", image_size=64, environment_state="live"), model)
    with pytest.raises(SmolMemError, match="needs a twin made with"):
        PerceivedLayoutEnv(TwinEnv(task="PickPlace", image_size=64), model)
    with pytest.raises(SmolMemError, match="at 64 px; this twin renders"):
        PerceivedLayoutEnv(TwinEnv(task="PickPlace", image_size=128, environment_state="layout"), model)
    with pytest.raises(SmolMemError, match="a perception or a noise"):
        PerceivedLayoutEnv(TwinEnv(task="PickPlace", image_size=64, environment_state="layout",
                                   environment_state_noise=0.01), model)
    # lerobot-eval's route: the env config wraps every twin it makes, and the simulator never loads the model
    cfg = SmolMemEnvConfig(task="SO101PickPlace-v0", image_size=64, environment_state="layout",
                           layout_perception=str(tmp_path / "model"))
    vec = cfg.create_envs(n_envs=1)["smolmem"][0]
    obs, _ = vec.reset(seed=[7])
    np.testing.assert_allclose(obs["environment_state"][0], expected, atol=1e-6)
    vec.close()


def test_eval_refuses_a_perception_for_a_checkpoint_that_does_not_read_the_layout(tmp_path):
    from policy_batches import env_state_config

    from smolmem.evaluate.rollouts import EvalSpec, evaluate
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    small_perception().save(tmp_path / "model")
    SmolMemPolicy(env_state_config()).save_pretrained(tmp_path / "plain")
    with pytest.raises(SmolMemError, match="--perception predicts the first frame's layout"):
        evaluate(EvalSpec(policy_path=str(tmp_path / "plain"), task="SO101PickPlace-v0",
                          layout_perception=str(tmp_path / "model")))


def test_training_finds_the_goal_on_held_out_layouts(tmp_path):
    """300 steps on 64-pixel renders place the bowl or target far better than the mean (goal 2.0 cm against the
    mean's 9.2 here); without the heatmap loss the same run stays at the mean's error (10.7 cm)."""
    torch.manual_seed(0)
    report = train_layout_perception(PerceptionTrainSpec(output_dir=tmp_path, layouts=400, val_layouts=100,
                                                         steps=TRAIN_STEPS, batch_size=32, lr=3e-3, image_size=64,
                                                         cameras=["top"], eval_every=TRAIN_STEPS))
    held, mean = report["held_out"], report["predicting_the_mean"]
    assert held["goal_xy_cm"] < 0.6 * mean["goal_xy_cm"], (held, mean)
    saved = json.loads((tmp_path / "perception_report.json").read_text())
    assert saved["held_out"] == held and Path(saved["model"]).is_dir()
    LayoutPerception.load(saved["model"])



def test_the_yaw_window_reads_which_way_the_cube_is_turned(tmp_path, caplog):
    """The cube is ~4 px in the 128-pixel top camera: read from its own 16-pixel window, 400 steps get its yaw to
    10 deg RMS here (4.8 deg at the demo's 1000 steps on 4000 layouts), against the mean's 25. From the
    keypoints alone (`yaw_crops={}`) the same run gets 27 deg (docs/twins.md)."""
    torch.manual_seed(0)
    with caplog.at_level(logging.WARNING, logger="smolmem.perception.train"):
        report = train_layout_perception(PerceptionTrainSpec(output_dir=tmp_path, layouts=800, val_layouts=100,
                                                             steps=400, batch_size=32, lr=3e-3, image_size=128,
                                                             cameras=["top"], eval_every=400))
    held, mean = report["held_out"], report["predicting_the_mean"]
    assert held["object_yaw_deg"] < 0.6 * mean["object_yaw_deg"], (held, mean)
    assert "yaw was not learnt" not in caplog.text
    assert LayoutPerception.load(tmp_path / "model").config.yaw_crops == {"top": 16}


def test_a_yaw_left_at_its_mean_is_reported_with_what_to_do(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="smolmem.perception.train"):
        train_layout_perception(PerceptionTrainSpec(output_dir=tmp_path, layouts=40, val_layouts=20, steps=2,
                                                    batch_size=8, image_size=64, cameras=["top"], eval_every=2))
    assert "yaw was not learnt" in caplog.text and "another --seed or more --steps" in caplog.text


def test_the_window_sits_on_the_peak_not_where_the_spread_pulls_the_soft_argmax():
    from smolmem.perception.model import peak_point, spatial_soft_argmax

    logits = torch.zeros(1, 1, 32, 32)
    logits[0, 0, 8, 24] = 8.0  # a clear peak at (x, y) = (0.53, -0.47), and a flat rest over the whole map
    peak = peak_point(logits[:, 0])
    whole, _ = spatial_soft_argmax(logits, torch.zeros(1, 1, 32, 32))
    np.testing.assert_allclose(peak[0].numpy(), [49 / 32 - 1, 17 / 32 - 1], atol=0.02)
    assert abs(whole[0, 0, 0].item()) < 0.45  # the spread pulled it towards the centre


def test_a_perception_saved_without_a_yaw_window_still_loads(tmp_path):
    model = small_perception(cameras=("top",))
    model.config.yaw_crops = {}
    model = LayoutPerception(model.config)
    model.save(tmp_path / "model")
    config = tmp_path / "model" / "config.json"
    raw = json.loads(config.read_text())
    del raw["yaw_crops"]  # as models written before it existed
    config.write_text(json.dumps(raw))
    loaded = LayoutPerception.load(tmp_path / "model")
    assert loaded.config.yaw_crops == {} and not loaded.crops
    with pytest.raises(SmolMemError, match="does not see"):
        LayoutPerception(LayoutPerceptionConfig(cameras=["top"], yaw_crops={"wrist": 48}))


def test_a_perception_saved_before_the_window_pooling_was_a_setting_loads_as_it_was(tmp_path):
    model = small_perception()
    model.config.yaw_pool = 2
    model = LayoutPerception(model.config)  # the window reader as it was built before: pooled to 2 x 2
    frames = render_layouts("PickPlace", "so101", [3], ["top"], 64, progress=False)
    before = model.predict({"top": frames.images["top"][0]}, frames.instructions[0])
    model.save(tmp_path / "model")
    config = tmp_path / "model" / "config.json"
    raw = json.loads(config.read_text())
    del raw["yaw_pool"]
    config.write_text(json.dumps(raw))
    loaded = LayoutPerception.load(tmp_path / "model")
    assert loaded.config.yaw_pool == 2 and LayoutPerceptionConfig().yaw_pool == 4
    np.testing.assert_allclose(loaded.predict({"top": frames.images["top"][0]}, frames.instructions[0]), before,
                               atol=1e-6)
    # and as a policy checkpoint keeps it, inside its config (a `seeing` checkpoint attached before the setting)
    from smolmem.policy.perceived_layout import PerceivedLayout, perception_settings

    settings = json.loads(perception_settings(model))
    del settings["yaw_pool"]
    PerceivedLayout(json.dumps(settings), 6).perception.load_state_dict(model.state_dict())


def test_a_pooled_stem_reads_its_camera_at_a_lower_resolution_and_the_setting_is_saved(tmp_path):
    """stem_pool averages a camera's image before its stem: detail that averages away within a 4x4 block does not
    reach the pooled camera's score maps, while the same detail moves the full-resolution camera's."""
    torch.manual_seed(0)
    model = LayoutPerception(LayoutPerceptionConfig(cameras=["top", "wrist"], stem_pool={"wrist": 4}, channels=8,
                                                    keypoints=4, vocab=[PAD, UNK, "red"])).eval()
    images = {c: torch.rand(2, 3, 128, 128) * 0.5 + 0.25 for c in ("top", "wrist")}
    ids, lengths = model.batch_tokens(["red", "red"])
    _, maps = model(images, ids, lengths, return_maps=True)
    assert maps["top"].shape[-2:] == (32, 32) and maps["wrist"].shape[-2:] == (8, 8)
    checker = (torch.arange(128)[:, None] + torch.arange(128)[None, :]) % 2 * 0.4 - 0.2  # zero mean in 4x4 blocks
    _, moved = model({c: x + checker for c, x in images.items()}, ids, lengths, return_maps=True)
    assert torch.allclose(moved["wrist"], maps["wrist"], atol=1e-5)
    assert not torch.allclose(moved["top"], maps["top"], atol=1e-3)
    model.save(tmp_path / "model")
    assert LayoutPerception.load(tmp_path / "model").config.stem_pool == {"wrist": 4}
    with pytest.raises(SmolMemError, match="stem_pool"):
        LayoutPerception(LayoutPerceptionConfig(cameras=["top"], stem_pool={"wrist": 4}))


def test_cli_reports_bad_arguments_in_one_line(tmp_path):
    proc = subprocess.run([str(BIN / "smolmem"), "perception", "train", "--task", "Stack", "--output", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown task 'Stack'" in proc.stderr and "Traceback" not in proc.stderr
    for flag, value, message in (("--relocate", "1.5", "share of the images"), ("--locate-px", "4", "8 to 64"),
                                 ("--test-shift-px", "9", "0 (off) to 4 pixels"),
                                 ("--wrist-pool", "0", "1 (full resolution) to 8")):
        proc = subprocess.run([str(BIN / "smolmem"), "perception", "train", "--dataset-root", str(tmp_path),
                               "--calibrated", flag, value, "--output", str(tmp_path / "out")],
                              capture_output=True, text=True)
        assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
        assert not (tmp_path / "out").exists()


def test_labels_project_onto_the_named_cube_and_the_heatmap_loss_rewards_finding_it():
    from smolmem.perception.train import heatmap_loss
    from smolmem.sim.tasks.base import COLORS

    frames = render_layouts("PickPlace", "so101", list(range(6)), ["top"], 128, progress=False)
    chroma = {name: np.array(rgb) / sum(rgb) for name, rgb in COLORS.items()}
    for i in range(6):
        u, v = frames.image_points["top"][i, 0]
        pixel = frames.images["top"][i][int((v + 1) / 2 * 128), int((u + 1) / 2 * 128)].astype(float)
        seen = min(chroma, key=lambda n: np.abs(chroma[n] - pixel / pixel.sum()).sum())
        named = re.search(r"(\w+) (?:cube|block)", frames.instructions[i]).group(1)
        assert seen == named, (i, frames.instructions[i], pixel)
    points = torch.tensor([[[0.5, -0.5], [-0.5, 0.5]]])
    right = torch.zeros(1, 2, 32, 32)
    right[0, 0, 7, 23], right[0, 1, 23, 7] = 10.0, 10.0  # the cells at (x, y) = (0.5, -0.5) and (-0.5, 0.5)
    wrong = right.flip(-1)
    assert heatmap_loss({"top": right}, {"top": points}, 0.1) < heatmap_loss({"top": wrong}, {"top": points}, 0.1)
    hidden = torch.full_like(points, float("nan"))
    assert heatmap_loss({"top": wrong}, {"top": hidden}, 0.1) == 0


def test_the_locator_finds_the_named_cube_at_full_resolution_from_a_guess_cells_away():
    """A 3-pixel cube named by colour beside a distractor in the same window: from guesses ~3 pixels off (where a
    4x-downsampled peak lands), the trained locator puts it within a pixel, and naming the other colour moves it."""
    from smolmem.perception.model import ObjectLocator

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    size, colours = 48, {"red": (1.0, -1.0, -1.0), "blue": (-1.0, -1.0, 1.0)}
    vocab = {"red": 0, "blue": 1}
    text_of = torch.nn.Embedding(2, 8)

    def batch(n: int):
        images = torch.full((n, 3, size, size), -0.2) + 0.05 * torch.randn(n, 3, size, size)
        named, where = [], []
        for i in range(n):
            spots = rng.integers(12, size - 12, size=(2, 2))
            spots[1] = spots[0] + rng.choice([-1, 1], size=2) * rng.integers(4, 7, size=2)  # the distractor nearby
            order = list(colours) if rng.random() < 0.5 else list(colours)[::-1]
            for (x, y), colour in zip(spots, order, strict=True):
                images[i, :, y - 1:y + 2, x - 1:x + 2] = torch.tensor(colours[colour])[:, None, None]
            named.append(vocab[order[0]])
            where.append((spots[0] * 2 + 1) / size - 1)  # pixel centre in [-1, 1]
        truth = torch.tensor(np.array(where), dtype=torch.float32)
        guess = truth + torch.randn(n, 2) * 3 * 2 / size
        return images, torch.tensor(named), truth, guess

    locator = ObjectLocator(16, size, text_dim=8)
    params = [*locator.parameters(), *text_of.parameters()]
    optim = torch.optim.Adam(params, lr=3e-3)
    for _ in range(150):
        images, named, truth, guess = batch(16)
        loss = ((locator(images, guess, text_of(named)) - truth) * size / 2).abs().mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
    images, named, truth, guess = batch(200)
    with torch.no_grad():
        found = (locator(images, guess, text_of(named)) - truth).norm(dim=-1) * size / 2
        other = (locator(images, guess, text_of(1 - named)) - truth).norm(dim=-1) * size / 2
    before = (guess - truth).norm(dim=-1) * size / 2
    assert before.median() > 3 and found.median() < 1.0, (before.median(), found.median())
    assert other.median() > 3  # the instruction chooses the cube

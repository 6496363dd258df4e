"""`smolmem eval`: confidence intervals, log parsing, feature checks, and agreement with lerobot-eval."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from smolmem.errors import SmolMemError
from smolmem.evaluate.stats import success_summary, wilson_interval
from smolmem.training.lerobot_runs import parse_loss_line

BIN = Path(sys.executable).parent


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634),
                                                  (10, 10, 0.7225, 1.0), (16, 20, 0.5840, 0.9193)])
def test_wilson_interval_matches_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_interval_rejects_impossible_counts():
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    s = success_summary([True, False, True, True])
    assert s["n"] == 4 and s["successes"] == 3 and s["pc_success"] == 75.0 and s["ci95"][0] < 75 < s["ci95"][1]


def test_parse_lerobot_train_metric_lines():
    line = "INFO 2026-12-13 10:41:11 ot_train.py:641 step:1K smpl:8K ep:2 epch:0.04 loss:1.630 grdn:11.341 lr:2.5e-04"
    assert parse_loss_line(line) == (1000, 1.63)
    assert parse_loss_line("step:25 smpl:200 ep:2 epch:0.04 loss:0.878 grdn:5.6") == (25, 0.878)
    assert parse_loss_line("Training:  5%| 26/500 [00:43<10:02,  1.27s/step]") is None


def test_feature_mismatch_names_the_keys_and_the_rename(tmp_path):
    from lerobot.configs import FeatureType, PolicyFeature

    from smolmem.evaluate.rollouts import EvalSpec, check_features, env_config
    from smolmem.policy.configuration_smolmem import SmolMemConfig

    cfg = SmolMemConfig(backbone="tiny", device="cpu", push_to_hub=False)
    cfg.input_features = {"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
                          "observation.state": PolicyFeature(FeatureType.STATE, (6,))}
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (6,))}
    env = env_config(EvalSpec(policy_path="x", cameras=["top"]))
    with pytest.raises(SmolMemError) as err:
        check_features(cfg, env, {})
    msg = str(err.value)
    assert "observation.images.front" in msg and "observation.images.top" in msg and "--rename-map" in msg
    check_features(cfg, env, {"observation.images.top": "observation.images.front"})  # renamed: accepted


def test_eval_of_a_missing_checkpoint_is_one_line(tmp_path):
    proc = subprocess.run([str(BIN / "smolmem"), "eval", "--policy", str(tmp_path / "nope"), "--episodes", "1",
                           "--output", str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "cannot read a LeRobot policy checkpoint" in proc.stderr and "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def tiny_smolmem(cue_dataset, tmp_path_factory):
    """A tiny SmolMem trained for two steps by lerobot-train (stochastic: flow-matching noise)."""
    out = tmp_path_factory.mktemp("tiny") / "run"
    proc = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=smolmem", "--policy.backbone=tiny",
                           "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.memory_group_size=2",
                           "--policy.use_world_model=false", "--policy.push_to_hub=false", "--policy.device=cpu",
                           f"--dataset.repo_id={cue_dataset.repo_id}", f"--dataset.root={cue_dataset.root}",
                           "--steps=2", "--batch_size=2", "--num_workers=0", f"--output_dir={out}", "--save_freq=2"],
                          capture_output=True, text=True, timeout=600, cwd=out.parent)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.slow
def test_smolmem_eval_agrees_with_lerobot_eval(tiny_smolmem, tmp_path):
    """Same seeds, one worker: the same episodes as lerobot-eval (same success, same final arm pose)."""
    n, seed = 2, 7
    ours = tmp_path / "ours"
    proc = subprocess.run([str(BIN / "smolmem"), "eval", "--policy", str(tiny_smolmem), "--task", "PickPlace",
                           "--episodes", str(n), "--seed", str(seed), "--workers", "1", "--videos", "2",
                           "--image-size", "64", "--output", str(ours)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Loading weights" not in proc.stdout + proc.stderr  # LeRobot's print goes to the log, not the console
    theirs = tmp_path / "theirs"
    proc = subprocess.run([str(BIN / "lerobot-eval"), f"--policy.path={tiny_smolmem}", "--env.type=smolmem",
                           "--env.task=SO101PickPlace-v0", "--env.image_size=64", f"--eval.n_episodes={n}",
                           "--eval.batch_size=1", f"--seed={seed}", "--policy.device=cpu", f"--output_dir={theirs}"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    mine = json.loads((ours / "eval_info.json").read_text())
    ref = json.loads((theirs / "eval_info.json").read_text())
    assert [e["seed"] for e in mine["per_episode"]] == list(range(seed, seed + n))
    # LeRobot 0.6.1 keeps per-episode outcomes in per_task[i]["metrics"]["successes"]
    ref_success = [bool(s) for t in ref["per_task"] for s in t["metrics"]["successes"]]
    assert len(ref_success) == n, f"lerobot-eval's eval_info.json has no per-episode results: {list(ref)}"
    assert ref_success == [e["success"] for e in mine["per_episode"]]
    from smolmem.sim.tasks.pick_place import OUTCOMES

    # how each episode ended, and the failed ones counted by it
    assert all(e["outcome"] in OUTCOMES for e in mine["per_episode"]), mine["per_episode"]
    assert sum(mine["summary"]["failures"].values()) == n - sum(ref_success)
    # the trajectories themselves: every frame of lerobot-eval's videos (top camera) matches ours, up to
    # video compression, and differs from another seed's
    import av
    import numpy as np

    def frames(path):
        with av.open(str(path)) as c:
            return np.array([f.to_ndarray(format="rgb24") for f in c.decode(video=0)], dtype=float)

    def diff(a, b):
        n = min(len(a), len(b))
        return float(np.abs(a[:n] - b[:n]).mean(axis=(1, 2, 3)).max())

    theirs_first, theirs_second = (frames(p) for p in sorted((theirs / "videos").rglob("eval_episode_*.mp4"))[:2])
    ours_first = frames(ours / "videos" / f"episode_seed{seed}.mp4")[:, :128:2, :128:2]  # top tile, drawn x2
    assert diff(ours_first, theirs_first) < 6 < diff(ours_first, theirs_second)
    assert (ours / "success.png").is_file()


@pytest.mark.slow
def test_an_episodes_outcome_does_not_depend_on_how_seeds_are_split_between_workers(tiny_smolmem):
    import numpy as np

    from smolmem.evaluate.rollouts import EvalSpec, evaluate

    def episodes(workers):
        info = evaluate(EvalSpec(policy_path=str(tiny_smolmem), task="SO101CueRecall-v0", episodes=2, start_seed=8,
                                 workers=workers, videos=0, image_size=64))
        return [(e["seed"], e["success"], e["steps"]) for e in info["per_episode"]], [
            e["last_action"] for e in info["per_episode"]]

    # seed 9 runs second in one worker, first in the other; one worker has two threads, two have one each, so
    # the last actions agree up to the rounding of a differently threaded matmul
    (one, one_last), (two, two_last) = episodes(1), episodes(2)
    assert one == two
    np.testing.assert_allclose(one_last, two_last, atol=1e-3)


def test_gate_bar_length_follows_the_gate():
    import numpy as np

    from smolmem.evaluate.rollouts import draw_gate_frame

    cams = np.zeros((64, 64, 3), np.uint8)

    def orange_pixels(gate):
        img = draw_gate_frame(cams, cams, gate, 10, "x")
        return int(((img[..., 0] > 200) & (img[..., 1] > 120) & (img[..., 1] < 180) & (img[..., 2] < 60)).sum())

    low, high = orange_pixels(0.2), orange_pixels(0.8)
    assert high > 3 * low > 0
    assert draw_gate_frame(cams, None, None, 0, "x").shape == (128 + 40, 128, 3)


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--n-action-steps", "11", "n_action_steps 11 is outside 1..10"),
    ("--noise-scale", "1.5", "--noise-scale is 1.5: use a value from 0"),
])
def test_a_policy_override_out_of_range_is_refused_before_any_rollout(tiny_smolmem, tmp_path, option, value, message):
    proc = subprocess.run([str(BIN / "smolmem"), "eval", "--policy", str(tiny_smolmem), "--task", "PickPlace",
                           "--episodes", "1", option, value, "--output", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "eval_info.json").exists()

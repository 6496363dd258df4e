"""Training launches are checked against SmolMemConfig before anything is spawned."""

import dataclasses
import re
from pathlib import Path

import pytest

from smolmem.errors import SmolMemError
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.training.lerobot_runs import run_lerobot_train
from smolmem.training.policy_args import check_policy_args
from smolmem.training.presets import PRESETS, preset_args

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("args, message", [
    (["--policy.backbon=nano"], r"--policy.backbon is not a SmolMem setting: did you mean --policy.backbone\?"),
    (["--policy.vlm_layers=two"], "vlm_layers is int"),
    (["--policy.use_memory=yes"], "use_memory is bool"),
    (["--policy.optimizer_lr=fast"], "optimizer_lr is float"),
    (["--policy.environment_state_ignore=object.yaw"], r"lists are in brackets"),
])
def test_a_wrong_policy_argument_fails_naming_the_field(args, message):
    with pytest.raises(SmolMemError, match=message):
        check_policy_args(["--policy.type=smolmem", *args])


def test_right_arguments_and_other_policies_pass():
    check_policy_args(["--policy.type=smolmem", '--policy.environment_state_ignore=["object.z"]',
                       "--policy.environment_state_ignore=[object.yaw]", "--policy.world_model_path=null",
                       "--policy.use_amp=false", "--policy.memory_group_size=5", "--policy.optimizer_lr=4e-4"])
    check_policy_args(["--policy.type=act", "--policy.backbon=whatever"])  # LeRobot checks its own
    for name in PRESETS:
        check_policy_args(["--policy.type=smolmem", *preset_args(name)])


def test_every_policy_setting_the_project_writes_exists():
    """Recipes, benchmarks and the Python that builds launches name only real SmolMem fields."""
    fields = {f.name for f in dataclasses.fields(SmolMemConfig)} | {"type", "path", "pretrained_path"}
    act_only = {"pretrained_backbone_weights"}  # the ACT baseline's
    files = [*REPO.glob("smolmem/**/*.py"), *REPO.glob("recipes/*.sh"), *REPO.glob("benchmarks/*.sh"),
             *REPO.glob("benchmarks/*.py")]
    written = {(f.relative_to(REPO), m) for f in files for m in re.findall(r"--policy\.([a-z_]+)=", f.read_text())}
    assert len(written) > 30
    unknown = sorted((str(f), m) for f, m in written if m not in fields | act_only)
    assert not unknown, unknown


def test_the_python_that_shell_recipes_run_runs():
    """`$("$BIN/python" -c "from smolmem...")` in recipes and benchmarks: each runs and prints a launch's arguments."""
    import subprocess
    import sys

    snippets = [(f, m) for f in [*REPO.glob("recipes/*.sh"), *REPO.glob("benchmarks/*.sh")]
                for m in re.findall(r'\$\("\$BIN/python" -c "(from smolmem[^"]+)"\)', f.read_text())]
    assert len(snippets) >= 3
    for path, code in snippets:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0 and "--policy." in proc.stdout, (str(path), proc.stderr[-1000:])


def test_the_launch_fails_before_spawning(tmp_path):
    with pytest.raises(SmolMemError, match="did you mean --policy.n_action_steps"):
        run_lerobot_train(["--policy.type=smolmem", "--policy.n_action_step=5"], tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_typed_settings_render_as_draccus_reads_them_and_are_checked():
    from smolmem.demo.pipeline import BASE_SETTINGS
    from smolmem.demo.plan import VARIANTS
    from smolmem.training.policy_args import policy_args, train_args

    assert policy_args(use_memory=False, environment_state_ignore=["object.z"], world_model_path=None,
                       optimizer_lr=4e-4, spatial_keypoints=8) == [
        "--policy.use_memory=false", '--policy.environment_state_ignore=["object.z"]',
        "--policy.world_model_path=null", "--policy.optimizer_lr=0.0004", "--policy.spatial_keypoints=8"]
    assert train_args(batch_size=32, steps=1600) == ["--batch_size=32", "--steps=1600"]
    with pytest.raises(SmolMemError, match="did you mean --policy.use_memory"):
        policy_args(use_memroy=True)
    with pytest.raises(SmolMemError, match="spatial_keypoints is int"):
        policy_args(spatial_keypoints="eight")
    for settings in [BASE_SETTINGS, *VARIANTS.values()]:
        policy_args(**settings)


def test_smolmem_train_init_from_reaches_both_stages(monkeypatch, tmp_path):
    """`smolmem train --init-from SMOLVLA` starts both lerobot-train runs from that SmolVLA."""
    import argparse

    from smolmem.cli import train

    runs = []

    def fake_run(args, out, say):
        runs.append(args)
        return out / "checkpoints" / "last" / "pretrained_model"

    monkeypatch.setattr(train, "run_lerobot_train", fake_run)
    args = argparse.Namespace(output_dir=tmp_path / "runs", preset="smolvlm2-gpu", backbone="nano", device="cuda",
                              repo_id="you/pick", root=None, world_model_steps=10, steps=20, lerobot_args=[],
                              init_from="lerobot/smolvla_base", save_freq=None)
    assert train.cmd_train(args) == 0
    assert len(runs) == 2 and all("--policy.init_from=lerobot/smolvla_base" in r for r in runs)


def test_smolmem_train_keeps_a_checkpoint_every_save_freq_steps(monkeypatch, tmp_path):
    """`--save-freq N` keeps the policy's checkpoints along the way (a learning curve's); the default keeps the
    last one only, and a frequency beyond the run is refused before anything starts."""
    import argparse

    from smolmem.cli import train

    runs = []
    monkeypatch.setattr(train, "run_lerobot_train", lambda args, out, say: runs.append(args) or out)
    args = argparse.Namespace(output_dir=tmp_path / "runs", preset="nano-cpu", backbone="nano", device="cpu",
                              repo_id="you/pick", root=None, world_model_steps=0, steps=1600, init_from=None,
                              lerobot_args=["--save_freq=7"], save_freq=400)
    assert train.cmd_train(args) == 0
    assert [a for a in runs[-1] if a.startswith("--save_freq=")][-1] == "--save_freq=400"  # the last one wins
    args.save_freq = None
    train.cmd_train(args)
    assert [a for a in runs[-1] if a.startswith("--save_freq=")][-1] == "--save_freq=1600"
    args.save_freq = 2000
    with pytest.raises(SmolMemError, match="--save-freq must be 1 to --steps"):
        train.cmd_train(args)
    assert len(runs) == 2

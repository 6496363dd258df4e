"""A policy checkpoint that carries its own layout perception: the policy told the layout, the perception that
sees it, and the environment-state statistics that join them, written as one LeRobot checkpoint."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from lerobot.utils.constants import OBS_ENV_STATE

from smolmem.errors import SmolMemError
from smolmem.perception.model import LayoutPerception


def normaliser_statistics(checkpoint: Path) -> tuple[list[float], list[float]]:
    """The mean and std of observation.environment_state that a checkpoint's preprocessor normalises with."""
    from safetensors.torch import load_file

    for file in sorted(Path(checkpoint).glob("policy_preprocessor_step_*_normalizer_processor.safetensors")):
        stats = load_file(str(file))
        mean, std = stats.get(f"{OBS_ENV_STATE}.mean"), stats.get(f"{OBS_ENV_STATE}.std")
        if mean is not None and std is not None:
            return mean.tolist(), std.tolist()
    raise SmolMemError(f"{checkpoint} has no normaliser statistics for {OBS_ENV_STATE}: attach a perception to a "
                       "policy trained with --policy.use_environment_state=true (its pretrained_model folder)")


def attach_to_checkpoint(policy_dir: Path, perception_dir: Path, output: Path, test_shift_px: int | None = None) -> Path:
    """Copy a SmolMem checkpoint to `output` with `perception_dir`'s perception inside (its test-time shifts set
    to `test_shift_px` when given); nothing is left half-written."""
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    policy_dir, output = Path(policy_dir), Path(output)
    if output.exists():
        raise SmolMemError(f"{output} exists: choose a new --output (nothing was written)")
    perception = LayoutPerception.load(perception_dir)
    if test_shift_px is not None:
        perception.config.test_shift_px = test_shift_px
    mean, std = normaliser_statistics(policy_dir)
    policy = SmolMemPolicy.from_pretrained(policy_dir)
    policy.attach_layout_perception(perception, mean, std)
    output.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{output.name}.", dir=output.parent))
    try:
        for item in policy_dir.iterdir():  # the processors, train_config.json, the model card
            if item.is_file() and item.name not in ("config.json", "model.safetensors"):
                shutil.copy2(item, work / item.name)
        policy.save_pretrained(work)
        work.rename(output)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return output

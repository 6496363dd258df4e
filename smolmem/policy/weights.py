"""Which of a SmolMem policy's weights its checkpoint keeps, and how they load back: the frozen pretrained backbone
is left out (reloaded from its own source), everything else loads strictly, a stage-1 world model loads on its own,
and a checkpoint of another type or a newer format is refused with the fix."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from torch import Tensor, nn

from smolmem.errors import SmolMemError
from smolmem.policy.checkpoint import read_policy_config
from smolmem.policy.configuration_smolmem import CHECKPOINT_FORMAT, SmolMemConfig

if TYPE_CHECKING:
    from lerobot.configs.policies import PreTrainedConfig

PRETRAINED_PREFIXES = ("model.backbone.lm.", "model.backbone.vision.")  # reloaded from their source, not saved
_FIX = "Was config.json edited, or written by another smolmem version? Use the config.json saved with them"


def saved_state_dict(policy: nn.Module, config: SmolMemConfig) -> dict[str, Tensor] | None:
    """What `save_pretrained` writes: all but the frozen pretrained backbone (None: everything, the tiny backbone)."""
    if config.backbone == "tiny":
        return None
    return {k: v for k, v in policy.state_dict().items() if not k.startswith(PRETRAINED_PREFIXES)}


def load_strictly(policy: nn.Module, config: SmolMemConfig, model_file: str, map_location: str) -> None:
    """Load a checkpoint's weights, quiet about the frozen pretrained backbone that checkpoints leave out on purpose,
    and strict about everything else: a part left at its random initialisation would act without a word."""
    from lerobot.utils.device_utils import resolve_safetensors_device
    from safetensors.torch import load_model

    try:
        missing, unexpected = load_model(policy, model_file, strict=False,
                                         device=resolve_safetensors_device(map_location))
    except RuntimeError as err:  # torch: a tensor of another shape
        shapes = [line.strip().rstrip(".") for line in str(err).splitlines() if "size mismatch" in line]
        raise SmolMemError(f"the weights in {model_file} do not match its SmolMem config: "
                           f"{'; '.join(shapes[:3]) or str(err)[:300]}. {_FIX}") from None
    missing, unexpected = sorted(missing), sorted(unexpected)
    if config.backbone != "tiny":
        missing = [k for k in missing if not k.startswith(PRETRAINED_PREFIXES)]
    if missing or unexpected:
        raise SmolMemError(f"the weights in {model_file} do not match its SmolMem config: missing {missing[:5]}, "
                           f"unexpected {unexpected[:5]}. {_FIX}")


def load_world_model(world_model: nn.Module, path: str | Path) -> None:
    """The world model of a stage-1 checkpoint (a folder or a model.safetensors file)."""
    from safetensors.torch import load_file

    file = Path(path) / "model.safetensors" if Path(path).is_dir() else Path(path)
    if not file.is_file():
        raise SmolMemError(f"no world-model checkpoint at {path}: point --policy.world_model_path at the "
                           "pretrained_model folder of a training_stage=world_model run")
    prefix = "model.world_model."
    state = {k[len(prefix):]: v for k, v in load_file(str(file)).items() if k.startswith(prefix)}
    if not state:
        raise SmolMemError(f"{file} holds no world model (keys '{prefix}*')")
    world_model.load_state_dict(state)


def read_checkpoint_config(path: str | Path, **hub_options) -> SmolMemConfig:
    """A checkpoint's SmolMem config; another policy type or a newer checkpoint format is refused, saying how to
    load it instead. `hub_options`: those of `from_pretrained` (revision, token, ...)."""
    return require_smolmem_config(read_policy_config(path, **hub_options), path)


def require_smolmem_config(config: PreTrainedConfig, path: str | Path) -> SmolMemConfig:
    """`config` as a SmolMem config, or an error naming what it is and how to load it (another policy type), or
    that this smolmem is too old for it (a newer checkpoint format)."""
    if not isinstance(config, SmolMemConfig):
        raise SmolMemError(f"{path} is a '{config.type}' policy, not smolmem: load it with LeRobot's --policy.path "
                           f"or the {type(config).__name__.removesuffix('Config')}Policy class")
    if config.checkpoint_format > CHECKPOINT_FORMAT:
        raise SmolMemError(f"{path} was saved by a newer smolmem (checkpoint format {config.checkpoint_format}, "
                           f"this one reads {CHECKPOINT_FORMAT}): upgrade smolmem")
    return config

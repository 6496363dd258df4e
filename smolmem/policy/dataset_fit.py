"""What a SmolMem policy checks and takes from the dataset it is made for (LeRobot passes the dataset's metadata
when training starts): the joint units must match, a policy stage with the world model on needs a trained one, and
the config keeps the dataset's fps and, for a policy told the layout, the environment-state kind and the scale of
its training noise, so that evaluation gives what training read."""

from __future__ import annotations

import logging
from pathlib import Path

from lerobot.utils.constants import OBS_ENV_STATE

from smolmem.errors import SmolMemError
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.env_state_noise import xy_std
from smolmem.schema import KINEMATIC, LAYOUT, LIVE, environment_state_kind

logger = logging.getLogger(__name__)


def require_trained_world_model(config: SmolMemConfig) -> None:
    """Training the policy stage with the world model on needs a stage-1 world model to load and freeze: without
    one it would be a random network, frozen, fused into every chunk."""
    if (config.training_stage == "policy" and config.use_world_model and not config.world_model_path
            and not config.pretrained_path):
        raise SmolMemError("the world model is on (--policy.use_world_model=true, the default) but none was trained: "
                           "train both stages with `smolmem train`, or stage 1 with --policy.training_stage="
                           "world_model and pass its pretrained_model as --policy.world_model_path, or train without "
                           "it: --policy.use_world_model=false")


def fit_to_dataset(config: SmolMemConfig, meta) -> None:
    """Check `config` against a dataset's metadata (LeRobotDatasetMetadata or alike; None: nothing to check) and
    keep in it what inference needs to know of that dataset."""
    if meta is None:
        return
    features = getattr(meta, "features", None) or {}
    if getattr(meta, "root", None) is not None:  # training: the dataset's units must match
        from smolmem.curate.units import require_units

        require_units(meta.features, Path(meta.root), meta.robot_type, config.joint_units,
                      f"dataset {getattr(meta, 'repo_id', meta.root)}")
        require_trained_world_model(config)
    if getattr(meta, "fps", None):
        config.dataset_fps = float(meta.fps)
    if OBS_ENV_STATE in features and not config.use_environment_state:
        logger.info("the dataset carries %s (a simulator's privileged state); this policy does not read it: it "
                    "learns from the cameras, joints and instruction only (--policy.use_environment_state=true "
                    "trains the upper bound that is told it)", OBS_ENV_STATE)
    if config.use_environment_state:  # evaluation must give the kind it was trained on
        names = features.get(OBS_ENV_STATE, {}).get("names") or []
        kind = environment_state_kind(names, (LAYOUT, LIVE, KINEMATIC))
        if kind:
            config.environment_state_kind = kind
        std = (getattr(meta, "stats", None) or {}).get(OBS_ENV_STATE, {}).get("std")
        if kind and std is not None and len(names) == len(std):  # the training noise's scale
            config.environment_state_std = xy_std(names, std)


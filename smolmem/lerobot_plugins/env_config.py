"""`--env.type=smolmem`: lets `lerobot-eval` (and `lerobot-train`'s periodic eval) run a twin task."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from smolmem.schema import ENVIRONMENT_STATE_NAMES, GYM_NAMESPACE, MOTOR_NAMES, PERCEIVED_TWIN_ID


@EnvConfig.register_subclass("smolmem")
@dataclass
class SmolMemEnvConfig(EnvConfig):
    """A smolmem twin task, e.g. `--env.task=SO101CueRecall-v0` (any id registered under `smolmem/`)."""

    task: str | None = "SO101CueRecall-v0"
    fps: int = 30
    image_size: int = 128
    cameras: list[str] = field(default_factory=lambda: ["top", "wrist"])
    domain_randomization: bool = True
    episode_length: int | None = None
    # The task's privileged state (where the object is and where it goes) as observation.environment_state,
    # "layout" (at the first frame) or "live", for a checkpoint trained on it (`--policy.use_environment_state=true`).
    environment_state: str | None = None
    environment_state_noise: float = 0.0  # metres: a per-episode offset of its object and goal (x, y)
    # a `smolmem perception train` model folder: the "layout" is what it sees in the first frame, not the sim's
    layout_perception: str | None = None
    # PickPlace: "other" names the distractor instead (success: placing that one), "blank" gives no instruction
    language_probe: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        image = PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3))
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(len(MOTOR_NAMES),)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(len(MOTOR_NAMES),)),
            **{f"pixels/{cam}": image for cam in self.cameras},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{cam}": f"{OBS_IMAGES}.{cam}" for cam in self.cameras},
        }
        if self.environment_state:
            self.features["environment_state"] = PolicyFeature(type=FeatureType.ENV,
                                                               shape=(len(ENVIRONMENT_STATE_NAMES),))
            self.features_map["environment_state"] = OBS_ENV_STATE

    @property
    def package_name(self) -> str:
        return "smolmem.perception.twin" if self.layout_perception else "smolmem.sim"

    @property
    def gym_id(self) -> str:
        # with a perception, LeRobot's create_envs makes the registered wrapper, which makes the twin inside
        return PERCEIVED_TWIN_ID if self.layout_perception else self.twin_id

    @property
    def twin_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {"image_size": self.image_size, "cameras": tuple(self.cameras),
                  "domain_randomization": self.domain_randomization, "environment_state": self.environment_state,
                  "environment_state_noise": self.environment_state_noise}
        if self.language_probe:
            kwargs["language_probe"] = self.language_probe
        if self.layout_perception:
            kwargs = {"twin": self.twin_id, "perception": self.layout_perception, "twin_kwargs": kwargs}
        if self.episode_length:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs

"""`SmolMemConfig`: LeRobot policy config `--policy.type=smolmem` (backbone, expert, memory, world model)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig, OptimizerConfig
from lerobot.utils.constants import OBS_ENV_STATE

BACKBONES = ("smolvlm2", "nano", "tiny")
CHECKPOINT_FORMAT = 1  # bump when a change makes older checkpoints load wrongly


@OptimizerConfig.register_subclass("smolmem_adamw")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    """AdamW with PyTorch's fused kernel where the parameters allow it: on a CPU, the default loops over
    the ~100 parameter tensors op by op, ~3x slower (20 ms against 7 ms a step for the nano policy)."""

    def build(self, params) -> torch.optim.Optimizer:
        params = list(params)
        tensors = [t for p in params for t in (p["params"] if isinstance(p, dict) else [p])]
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        fused = all(t.device.type in ("cpu", "cuda") and t.dtype == torch.float32 for t in tensors)
        return torch.optim.AdamW(params, fused=fused or None, **kwargs)


@PreTrainedConfig.register_subclass("smolmem")
@dataclass
class SmolMemConfig(PreTrainedConfig):
    # Input / output structure
    n_obs_steps: int = 1
    chunk_size: int = 50
    n_action_steps: int = 50
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=lambda: {
        "VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.MEAN_STD,
        "ENV": NormalizationMode.MEAN_STD,
    })
    # Cameras that may be absent at run time; they are masked out explicitly (never zero-filled).
    optional_cameras: list[str] = field(default_factory=list)

    # Backbone: smolvlm2 (SmolVLM2-500M, Hub), nano (offline PyPI parts, CPU default) or tiny (tests)
    backbone: str = "nano"
    vlm_model_name: str = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"
    load_vlm_weights: bool = True  # False builds the architecture with random weights (benchmarks only)
    vlm_layers: int | None = None  # kept LM layers; default half of the model's
    image_size: int = 256  # nano: 256, or 128 (CPU mode, stride-16 grid); smolvlm2: 512 or 256
    tokenizer_max_length: int = 48
    # nano/tiny: the connector also sees each visual token's grid cell (sines and cosines of its row and
    # column). A CNN's features say what is in a cell, not where the cell is; SigLIP (smolvlm2) adds its own.
    # Off by default: it fits PickPlace better but moved no success rate, and its one demo run scored lower on
    # CueRecall (notes/results-history.md).
    vision_positions: bool = False

    # Start from a SmolVLA checkpoint (Hub id, e.g. lerobot/smolvla_base, or a pretrained_model folder): the VLM,
    # expert and projections take its exact shape and weights (smolvla_mode.py), and its tokenizer, instruction
    # length and denoising steps; backbone, image size and expert settings here then do not apply. Its config is
    # kept in `smolvla_config` (JSON) so that a saved checkpoint rebuilds without the SmolVLA one.
    init_from: str | None = None
    smolvla_config: str | None = None

    # Action expert and flow matching
    expert_width_multiplier: float = 0.75
    self_attn_every_n_layers: int = 2
    # Self-attention layers also read their LM layer's prefix, as SmolVLA's do. Off by default: on the demo's
    # data it changed neither the loss nor PickPlace and cost ~18% of a memory-on CPU step (notes/results-history.md).
    prefix_self_attn: bool = False
    # Trainable spatial readout: this many instruction-conditioned keypoints per camera (expected (x, y) of a
    # softmax over the 8x8 grid, readout.py) join the expert's cross-attention. 0 = off.
    spatial_keypoints: int = 0
    # The grid the keypoints read: 16 = the cached 8x8 tokens (stride 16 at 128 px); 8 = the nano backbone's
    # 16x16 stride-8 map (40 channels, cached with the prefix), fine enough for a 2.5 cm cube.
    spatial_stride: int = 16
    # Privileged, for twins only: the sim's observation.environment_state (object and goal position, recorded
    # with `smolmem sim record --environment-state`) as one more expert token. An upper bound for a policy that
    # has to see the layout, not a policy to deploy. Off: the key is dropped from the inputs if a dataset has it.
    use_environment_state: bool = False
    # The body joints' unit convention the policy is trained and run in: "degrees" (LeRobot 0.6.1's SO arms
    # and smolmem's twins) or "range_m100_100" (datasets from earlier LeRobot versions). A training dataset
    # known to hold the other one is refused (smolmem curate units converts it).
    joint_units: str = "degrees"
    environment_state_kind: str | None = None  # "layout" or "live": taken from the dataset; evaluation gives the same
    # Training only: offset the state's object and goal (x, y) by one Gaussian draw of this many metres per
    # sample, as a perception's error would, so that a policy told the layout learns to bear one (0: off).
    environment_state_train_noise: float = 0.0
    environment_state_std: list[float] | None = None  # the dataset's std of its (x, y) values, 0 for the others
    # Told values the policy never reads (held at the dataset's mean in training and at inference), e.g.
    # ["object.yaw"]: the layout perception does not see the cube's yaw, so a policy that learned to rely on
    # the told one fails through it (notes/results-history.md).
    environment_state_ignore: list[str] = field(default_factory=list)
    # A layout perception inside the checkpoint (`smolmem perception train`, e.g. on the same dataset's kinematic
    # labels): when a batch has no observation.environment_state (a real arm, a twin that renders pixels only), the
    # policy reads the first frame's layout through it and holds it for the episode. The folder is read when
    # training starts; its settings are then kept in `layout_perception` (JSON) and its weights in the checkpoint.
    layout_perception_path: str | None = None
    layout_perception: str | None = None
    num_steps: int = 10  # Euler steps at inference
    # At inference, the chunk's flow starts from the episode's noise times this (1: as trained; 0: every chunk from
    # zero, the flow's most typical chunk). Training is unchanged.
    inference_noise_scale: float = 1.0
    time_beta_alpha: float = 1.5
    time_beta_beta: float = 1.0

    # Perceptual-Cognitive Memory Bank
    use_memory: bool = True
    perceptual_memory: bool = True
    cognitive_memory: bool = True
    # With memory and world model off, the frame's perceptual tokens and cognitive token still reach the expert
    # (unfused): the memory-off control that differs from the memory policy by the bank alone.
    keep_streams: bool = False
    memory_capacity: int = 16
    memory_consolidation: str = "merge"  # merge | fifo
    memory_fusion: str = "gate"  # gate | add
    timestep_encoding: bool = True
    memory_dim: int = 256
    memory_heads: int = 4
    memory_layers: int = 2
    memory_write_fused: bool = False
    # Training sees groups of `memory_group_size` sorted frames of one episode, `memory_group_stride` apart.
    memory_group_size: int = 8
    memory_group_stride: int = 5
    # At inference, write memory every `observe_every` calls of select_action (1 = every frame).
    observe_every: int = 1
    # Frames per second of the training dataset, taken from its metadata when lerobot-train builds the policy.
    # LeRobot's processors pass `timestamp` but drop `frame_index`; the frame index (memory timesteps, cache
    # keys) is recovered as round(timestamp * dataset_fps).
    dataset_fps: float | None = None

    # Tiny latent world model
    use_world_model: bool = True
    world_model_horizon: int = 8
    world_model_dim: int = 256
    world_model_layers: int = 4
    world_model_path: str | None = None  # stage-1 checkpoint whose world model is loaded and frozen
    training_stage: str = "policy"  # "world_model" (stage 1) or "policy" (stage 2)

    # CPU training: keep the frozen vision tower's features of each dataset frame in RAM after first use
    # (bf16, ~160 KB per camera-frame for nano). Only valid without image augmentation.
    cache_vision_features: bool = False
    max_cached_frames: int = 20000
    # With the whole prefix cached: keep every Nth frame's prefix only; a frame between reuses the last kept
    # one (up to N-1 frames of observation lag, as a camera's latency). N times more frames fit in RAM.
    prefix_cache_every: int = 1
    # CPU training: keep the connector and state projection at their (seeded) initialisation. The whole prefix
    # is then a fixed function of each frame, so with cache_vision_features its per-layer keys/values are cached
    # too and the frozen language model runs once per dataset frame instead of forward+backward every step.
    freeze_connector: bool = False

    # CPU inference: torch threads (None leaves torch's default); bf16 weights for backbone and expert.
    cpu_threads: int | None = None
    # "bfloat16" applies set_inference_dtype when the policy is loaded for eval; "auto" does so only on a CPU with
    # native bf16 (smolmem.numerics) and stays float32 elsewhere, where bf16 is emulated and far slower. "int8"
    # (CPU, opt-in): the frozen backbone's linear layers in dynamic int8, the rest float32.
    inference_dtype: str = "float32"

    checkpoint_format: int = CHECKPOINT_FORMAT

    # Optimiser (SmolVLA's defaults)
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-10
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 1000
    scheduler_decay_steps: int = 30000
    scheduler_decay_lr: float = 2.5e-6
    # An exponential moving average of the trained weights (`policy/weight_average.py`), updated after every
    # optimiser step; checkpoints save the average. 0: off (the last step's weights, as LeRobot's policies).
    weight_average_decay: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        if self.backbone not in BACKBONES:
            raise ValueError(f"--policy.backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if not 10 <= self.chunk_size <= 50 and self.backbone != "tiny":
            raise ValueError(f"--policy.chunk_size must be between 10 and 50, got {self.chunk_size}")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size ({self.chunk_size})")
        if self.spatial_keypoints < 0:
            raise ValueError(f"--policy.spatial_keypoints must be 0 (off) or a keypoint count, got {self.spatial_keypoints}")
        if self.prefix_cache_every < 1:
            raise ValueError(f"--policy.prefix_cache_every must be 1 (every frame) or more, got {self.prefix_cache_every}")
        if self.spatial_stride not in (8, 16):
            raise ValueError(f"--policy.spatial_stride must be 16 (the 8x8 tokens) or 8 (a 16x16 grid), "
                             f"got {self.spatial_stride}")
        if self.spatial_stride == 8 and not self.spatial_keypoints:
            raise ValueError("--policy.spatial_stride=8 is the grid of the spatial readout: set "
                             "--policy.spatial_keypoints too (e.g. 8)")
        if self.joint_units not in ("degrees", "range_m100_100"):
            raise ValueError(f"--policy.joint_units must be 'degrees' or 'range_m100_100', got {self.joint_units!r}")
        if self.memory_consolidation not in ("merge", "fifo"):
            raise ValueError("--policy.memory_consolidation must be 'merge' or 'fifo'")
        if self.memory_fusion not in ("gate", "add"):
            raise ValueError("--policy.memory_fusion must be 'gate' or 'add'")
        if self.training_stage not in ("world_model", "policy"):
            raise ValueError("--policy.training_stage must be 'world_model' or 'policy'")
        if self.inference_dtype not in ("auto", "float32", "bfloat16", "int8"):
            raise ValueError("--policy.inference_dtype must be 'auto', 'float32', 'bfloat16' or 'int8'")
        if not 0.0 <= self.weight_average_decay < 1.0:
            raise ValueError(f"--policy.weight_average_decay must be 0 (off) or in (0, 1), e.g. 0.995; got "
                             f"{self.weight_average_decay}")
        if self.training_stage == "world_model" and not self.use_world_model:
            raise ValueError("training_stage=world_model needs use_world_model=true")

    @property
    def memory_on(self) -> bool:
        return self.use_memory and (self.perceptual_memory or self.cognitive_memory)

    @property
    def group_offsets(self) -> list[int]:
        """Frame offsets (<= 0) of one training sample's group, oldest first."""
        if self.training_stage == "world_model":
            return [0]
        if not self.memory_on:
            return [0]
        g, s = self.memory_group_size, self.memory_group_stride
        return [-(g - 1 - i) * s for i in range(g)]

    @property
    def observation_delta_indices(self) -> list[int]:
        if self.training_stage == "world_model":
            return [0, self.world_model_horizon]
        return self.group_offsets

    @property
    def action_delta_indices(self) -> list[int]:
        start = self.group_offsets[0]
        return list(range(start, self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError("SmolMem needs at least one camera (observation.images.<name>) in the dataset")
        if self.action_feature is None:
            raise ValueError("SmolMem needs an 'action' feature")
        if not 0 <= self.inference_noise_scale <= 1:
            raise ValueError(f"inference_noise_scale is {self.inference_noise_scale}: use a value from 0 (every chunk "
                             "from zero noise) to 1 (the noise it was trained from)")
        if self.environment_state_train_noise < 0:
            raise ValueError("environment_state_train_noise is a standard deviation in metres (>= 0)")
        if self.environment_state_ignore:
            from smolmem.policy.env_state_noise import ignored_dims

            ignored_dims(self.environment_state_ignore)  # names it does not know fail here, before training
        if (self.layout_perception_path or self.layout_perception) and not self.use_environment_state:
            raise ValueError("--policy.layout_perception_path feeds the layout a policy is told: it needs "
                             "--policy.use_environment_state=true")
        if self.use_environment_state and self.env_state_feature is None:
            raise ValueError("--policy.use_environment_state=true needs observation.environment_state in the dataset: "
                             "record the twin with `smolmem sim record --environment-state`")
        if not self.use_environment_state:  # privileged: read only when asked for
            self.input_features.pop(OBS_ENV_STATE, None)

    def get_optimizer_preset(self) -> AdamWConfig:
        return FusedAdamWConfig(lr=self.optimizer_lr, betas=self.optimizer_betas, eps=self.optimizer_eps,
                                weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(peak_lr=self.optimizer_lr, decay_lr=self.scheduler_decay_lr,
                                                    num_warmup_steps=self.scheduler_warmup_steps,
                                                    num_decay_steps=self.scheduler_decay_steps)

    @property
    def camera_keys(self) -> list[str]:
        return [k for k, f in self.input_features.items() if f.type is FeatureType.VISUAL]

"""`SmolMemPolicy`: a SmolVLA-shaped VLA with a Perceptual-Cognitive Memory Bank and a tiny latent world model.

Per frame: the frozen backbone encodes images + state + instruction into a prefix (per-layer K/V),
64 visual tokens per camera and a cognitive token. The memory streams retrieve from the episode's
bank and fuse; the world model imagines the visual tokens `world_model_horizon` frames ahead, which
join the perceptual stream; the fused tokens are appended to the expert's cross-attention context;
the expert integrates a flow-matching velocity into a chunk of actions. Then the frame is written to
the bank. Training runs the bank through a group of sorted frames of one episode, with the loss at
every frame; a frame only ever sees the bank built from earlier frames. The network is `SmolMemModel`
(model.py); this module owns LeRobot's interface: batches, the episode's bank, prefix caching, saving.
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor

from smolmem.console import prints_to_log
from smolmem.errors import SmolMemError
from smolmem.numerics import warn_slow_bf16
from smolmem.perception.model import LayoutPerception
from smolmem.policy import weights
from smolmem.policy.backbone import PrefixEncoding
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.dataset_fit import fit_to_dataset
from smolmem.policy.encoder import FrameEncoder
from smolmem.policy.env_state_noise import hold_ignored, ignored_dims, perception_like_offset
from smolmem.policy.episode_noise import EpisodeNoise
from smolmem.policy.frame_cache import FrameCache, frame_keys
from smolmem.policy.inference_numerics import InferenceNumerics
from smolmem.policy.inputs import PolicyInputs, frame_index, policy_inputs
from smolmem.policy.memory import BankState
from smolmem.policy.model import SmolMemModel, perceptual_mask, select_frames
from smolmem.policy.perceived_layout import PerceivedLayout
from smolmem.policy.weight_average import WeightAverage
from smolmem.policy.world_model import distillation_loss

logger = logging.getLogger(__name__)

class SmolMemPolicy(PreTrainedPolicy):
    config_class = SmolMemConfig
    name = "smolmem"

    def __init__(self, config: SmolMemConfig, dataset_stats: dict | None = None, *, load_world_model: bool = True,
                 **kwargs):
        super().__init__(config)
        config.validate_features()
        smolvla = None
        if config.init_from or config.smolvla_config:  # SmolVLA's network, camera order and tokenizer
            from smolmem.policy.smolvla_mode import build_from_smolvla, smolvla_config_of

            # a fresh start reads SmolVLA's weights; a saved checkpoint carries its SmolVLA config and weights
            load_smolvla = not config.smolvla_config
            smolvla = smolvla_config_of(config)
        self.config = config
        self.camera_keys = config.camera_keys
        self.state_dim = config.robot_state_feature.shape[0] if config.robot_state_feature else 0
        self.action_dim = config.action_feature.shape[0]
        if smolvla is not None:
            self.model = build_from_smolvla(config, smolvla, self.action_dim, len(self.camera_keys), load_smolvla)
        else:
            self.model = SmolMemModel(config, max(1, self.state_dim), self.action_dim, len(self.camera_keys))
        meta = kwargs.get("dataset_meta")
        fit_to_dataset(config, meta)
        self.perceived_layout = PerceivedLayout.for_policy(config, meta)
        self._warned_no_frame_index = False
        self._ignored_env_dims = ignored_dims(config.environment_state_ignore)
        self.encoder = FrameEncoder(self.model, config)  # the frozen parts' outputs, cached in training
        self.numerics = InferenceNumerics(self.model, config)
        if config.use_amp and str(config.device or "cpu").startswith("cpu"):
            warn_slow_bf16("--policy.use_amp=true (bf16 autocast)")
        if config.world_model_path and load_world_model:  # a saved stage-2 checkpoint carries its world model
            self.load_world_model(config.world_model_path)
        if config.training_stage == "policy" and config.use_world_model:
            self.model.world_model.requires_grad_(False)  # stage 2: the world model is frozen
        if config.freeze_connector:
            self.model.backbone.connector.requires_grad_(False)
            self.model.state_proj.requires_grad_(False)
        self.weight_average: WeightAverage | None = None  # built at the first update(), so inference holds no copy
        self.reset()

    def attach_layout_perception(self, perception: LayoutPerception, mean, std) -> None:
        """Make `perception` part of this policy (a policy told the layout, trained without one): `mean` and `std`
        are the training data's environment-state statistics, as its preprocessor normalises them."""
        if not self.config.use_environment_state:
            raise SmolMemError("this policy is not told the layout (--policy.use_environment_state=false): a layout "
                               "perception has nothing to feed")
        self.perceived_layout = PerceivedLayout.from_perception(perception, self.config, mean, std).to(
            self.model.expert.action_in.weight.device)

    # ---------------------------------------------------------------- episode state
    def reset(self) -> None:
        """Call at every episode start: empties the action queue and the memory bank."""
        self._queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        self._bank = BankState()
        self._step = 0
        self._layout: Tensor | None = None  # the perceived layout of this episode's first frame
        self._observed: tuple[int, PrefixEncoding, Tensor | None, Tensor | None] | None = None
        self._noise = EpisodeNoise()  # inference noise seeded by this episode's first observation

    def export_memory(self) -> dict[str, Tensor]:
        """The episode's memory state as flat tensors (safetensors-compatible), e.g. one per robot on a server:
        the bank, the step counter and the layout perceived at the episode's first frame."""
        out = {**self._bank.to_tensors(), "step": torch.tensor([self._step])}
        if self._layout is not None:
            out["layout"] = self._layout
        return out

    def restore_memory(self, tensors: dict[str, Tensor]) -> None:
        self.reset()
        tensors = dict(tensors)
        self._step = int(tensors.pop("step", torch.tensor([0])).item())
        device = self.config.device or "cpu"
        layout = tensors.pop("layout", None)
        self._layout = layout.to(device) if layout is not None else None
        self._bank = BankState.from_tensors({k: v.to(device) for k, v in tensors.items()})

    @property
    def memory_entries(self) -> int:
        """How many entries the episode's bank holds now."""
        return len(self._bank)

    # ---------------------------------------------------------------- inputs
    def inputs(self, batch: dict[str, Tensor], images_optional: bool = False) -> PolicyInputs:
        """The batch's cameras (with the mask of absent optional ones), state and instruction, checked
        (`policy/inputs.py`)."""
        return policy_inputs(batch, self.config, self.state_dim, images_optional)

    def _attach_env_state(self, enc: PrefixEncoding, batch: dict[str, Tensor], last_only: bool = False) -> None:
        """Give the encoding (B*G rows, sample-major) the batch's privileged environment state, when used."""
        if not self.config.use_environment_state:
            return
        env_state = batch.get(OBS_ENV_STATE)
        if env_state is None and self.perceived_layout is not None and not self.training:
            if self._layout is None:
                self._layout = self.perceived_layout(batch)
            env_state = self._layout
        if env_state is None:
            raise SmolMemError(f"this policy reads {OBS_ENV_STATE} (the sim's privileged state) and the batch has "
                               "none: evaluate it on a twin with --env.environment_state=layout or live (smolmem eval sets it)")
        env_state = env_state if env_state.dim() == 3 else env_state[:, None]
        if self.training and self.config.environment_state_train_noise:
            env_state = env_state + perception_like_offset(env_state, self.config.environment_state_std,
                                                           self.config.environment_state_train_noise)
        env_state = hold_ignored(env_state, self._ignored_env_dims)
        enc.env_state = (env_state[:, -1:] if last_only else env_state).flatten(0, 1).to(enc.cognitive.device)

    def _frame_index(self, batch: dict[str, Tensor]) -> Tensor | None:
        index = frame_index(batch, self.config.dataset_fps)
        if index is None and not self._warned_no_frame_index:
            logger.warning("the batch has neither frame_index nor timestamp with a known dataset fps: memory "
                           "timesteps count from 0 and the frame caches are off")
            self._warned_no_frame_index = True
        return index

    # ---------------------------------------------------------------- training
    @property
    def prefix_cache(self) -> FrameCache:
        """Dataset frame index -> packed prefix (with a frozen connector and cached features)."""
        return self.encoder.prefix_cache

    def fill_prefix_cache(self, batch: dict[str, Tensor]) -> int:
        """Encode and keep the prefix of each frame of a preprocessed batch of single frames, keyed by the
        batch's dataset `index`, so that training batches of those frames need no images; returns the
        number of frames cached."""
        if not self.encoder.caches_prefix:
            raise SmolMemError("fill_prefix_cache needs --policy.cache_vision_features=true and "
                               "--policy.freeze_connector=true")
        self.encoder.cached_prefix(batch["index"].reshape(-1).long().tolist(), self.inputs(batch))
        return len(self.encoder.prefix_cache)

    def get_optim_params(self):
        if self.config.training_stage == "world_model":
            return list(self.model.world_model.parameters())
        return [p for n, p in self.named_parameters() if p.requires_grad and ".world_model." not in f".{n}"]

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Training loss: the mean, or one value per sample with reduction="none" (LeRobot's sample weighting)."""
        if self.config.training_stage == "world_model":
            return self._world_model_loss(batch, reduction)
        prefix_cached = self.encoder.caches_prefix
        inputs = self.inputs(batch, images_optional=prefix_cached)
        state = inputs.state
        b, g = state.shape[:2]
        offsets = self.config.group_offsets
        if g != len(offsets):
            raise SmolMemError(f"expected {len(offsets)} frames per sample (memory group), got {g}")
        state_pad = batch.get(f"{OBS_STATE}_is_pad")
        frame_valid = ~state_pad.bool() if state_pad is not None else torch.ones(b, g, dtype=torch.bool,
                                                                                  device=state.device)
        frame_index = self._frame_index(batch)
        every = self.config.prefix_cache_every if prefix_cached else 1
        keys = (frame_keys(batch.get("index"), frame_index, offsets, b, every) if self.config.cache_vision_features
                else None)
        enc = self.encoder.training_prefix(inputs, keys, every)
        self._attach_env_state(enc, batch)
        now = torch.zeros(b, device=state.device) if frame_index is None else frame_index.reshape(b).float()
        actions, action_pad = batch[ACTION], batch.get(f"{ACTION}_is_pad")
        if actions.shape[-1] != self.action_dim:
            raise SmolMemError(f"the batch's actions have {actions.shape[-1]} values, the policy predicts {self.action_dim}")
        if action_pad is None:
            action_pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
        losses = self._group_losses(enc, now, actions, action_pad, frame_valid, b, g)
        # per sample: the mean over its valid frames (frames before the episode start carry no loss)
        w = frame_valid.float()
        per_sample = (losses * w).sum(1) / w.sum(1).clamp(min=1)
        loss = per_sample.mean()
        return (per_sample if reduction == "none" else loss), {"flow_loss": loss.item(), "frames": g}

    def _group_losses(self, enc: PrefixEncoding, now: Tensor, actions: Tensor, action_pad: Tensor,
                      frame_valid: Tensor, b: int, g: int) -> Tensor:
        """Flow loss of every frame (B, G): each frame reads the bank of the frames before it (all frames in one
        pass where that is exact, else frame by frame), then the expert runs once over all B*G frames
        (frame-major rows), which is cheaper on a CPU than G small passes."""
        offsets, n = self.config.group_offsets, self.config.chunk_size
        enc = select_frames(enc, torch.cat([torch.arange(b, device=now.device) * g + i for i in range(g)]))  # frame-major
        times = torch.stack([(now + off).clamp(min=0) for off in offsets])  # (G, B)
        if self.model.reads_group_at_once(g):
            extra, extra_mask = self.model.memory_group(enc, times)
        else:  # frame by frame: consolidation or fused writes make each frame's bank depend on the one before
            bank, extras, extra_masks = BankState(), [], []
            for i in range(g):  # frame i is rows i*b:(i+1)*b, a view
                e, m, bank = self.model.memory_step(select_frames(enc, slice(i * b, (i + 1) * b)), bank, times[i])
                extras.append(e)
                extra_masks.append(m)
            extra, extra_mask = (torch.cat(extras), torch.cat(extra_masks)) if extras[0] is not None else (None, None)
        ctx = self.model.context(enc, extra, extra_mask)
        starts = [off - offsets[0] for off in offsets]
        chunks = torch.cat([actions[:, s:s + n] for s in starts])
        pads = torch.cat([action_pad[:, s:s + n] | ~frame_valid[:, i:i + 1] for i, s in enumerate(starts)])
        return self.model.flow_loss(ctx, chunks, pads).view(g, b).T

    def update(self) -> None:
        """After every optimiser step (LeRobot's training loop calls it): fold the weights into their average
        when `--policy.weight_average_decay` is on."""
        if not self.config.weight_average_decay:
            return
        if self.weight_average is None:
            self.weight_average = WeightAverage(self, self.config.weight_average_decay)
        self.weight_average.update(self)

    def _world_model_loss(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        images, cam_mask, _, _, _ = self.inputs(batch)
        b, g = images.shape[:2]
        if g != 2:
            raise SmolMemError(f"world-model training expects frames (t, t+k), got {g} frames per sample")
        with torch.no_grad():
            feats = self.model.backbone.vision_features(images.flatten(0, 2)).reshape(b, 2, -1, self.model.backbone.feature_dim)
        mask = perceptual_mask(cam_mask)
        future_pad = batch.get(f"{self.camera_keys[0]}_is_pad")
        if future_pad is not None:
            mask = mask & ~future_pad[:, 1:2].bool()
        pred = self.model.world_model(feats[:, 0], token_mask=mask)
        per_sample = distillation_loss(pred, feats[:, 1], mask, per_sample=True)
        loss = per_sample.mean()
        return (per_sample if reduction == "none" else loss), {"world_model_loss": loss.item()}

    # ---------------------------------------------------------------- inference
    def train(self, mode: bool = True):
        numerics = getattr(self, "numerics", None)  # nn.Module's own __init__ may call train() before it exists
        if mode and numerics is not None:
            numerics.for_training()
        return super().train(mode)

    @torch.no_grad()
    def observe(self, batch: dict[str, Tensor]) -> None:
        """Encode the current frame and write it to memory without predicting actions."""
        if not self.training:
            self.numerics.apply_requested()
        images, cam_mask, state, lang_ids, lang_mask = self.inputs(batch)
        enc = self.encoder.encode(PolicyInputs(images[:, -1:], cam_mask, state[:, -1:], lang_ids, lang_mask))
        self._attach_env_state(enc, batch, last_only=True)
        t = torch.full((enc.cognitive.shape[0],), float(self._step), device=enc.cognitive.device)
        with self.numerics.autocast(enc.cognitive.device.type):
            extra, extra_mask, self._bank = self.model.memory_step(enc, self._bank, t)
        self._observed = (self._step, enc, extra, extra_mask)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None, **kwargs) -> Tensor:
        """A fresh chunk (B, chunk_size, action_dim). Reuses the encoding if this frame was just observed."""
        if self._observed is None or self._observed[0] != self._step:
            self.observe(batch)
        _, enc, extra, extra_mask = self._observed
        ctx = self.model.context(enc, extra, extra_mask)
        b = enc.cognitive.shape[0]
        if noise is None and not self.training:
            seen = [batch[OBS_STATE], *[batch[k] for k in self.camera_keys[:1] if k in batch]]
            noise = self._noise.sample(seen, (self.config.chunk_size, self.model.noise_dim), enc.cognitive.device)
            noise = noise * self.config.inference_noise_scale
        return self.model.sample_actions(ctx, b, self.action_dim, enc.cognitive.device, noise)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        if not self._queue:
            chunk = self.predict_action_chunk(batch)
            self._queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        elif self.config.memory_on and self._step % max(1, self.config.observe_every) == 0:
            self.observe(batch)
        self._step += 1
        return self._queue.popleft()

    def set_inference_dtype(self, dtype: torch.dtype | str) -> None:
        """CPU fast path: frozen backbone and action expert in bf16; memory and world model under bf16 autocast
        (their weights and the bank stay fp32). `"int8"`: the frozen backbone's linear layers in dynamic int8,
        everything else fp32; irreversible, so the policy can no longer train (`policy/inference_numerics.py`).

        For deployment; train in fp32 (or with LeRobot's `--policy.use_amp`)."""
        self.numerics.set(dtype)

    # ---------------------------------------------------------------- checkpoints
    def load_world_model(self, path: str | Path) -> None:
        """Load (and freeze) the world model of a stage-1 checkpoint (a folder or a model.safetensors file)."""
        weights.load_world_model(self.model.world_model, path)

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        if state_dict is None:
            state_dict = weights.saved_state_dict(self, self.config)
            if self.weight_average is not None:  # the averaged weights are the ones to deploy
                state_dict = self.weight_average.averaged(state_dict if state_dict is not None else self.state_dict())
        super()._save_pretrained(save_directory, state_dict)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        weights.load_strictly(model, model.config, model_file, map_location)
        return model

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs):
        config = (weights.read_checkpoint_config(pretrained_name_or_path, **kwargs) if config is None
                  else weights.require_smolmem_config(config, pretrained_name_or_path))
        kwargs.setdefault("load_world_model", False)  # its weights are in this checkpoint already
        with prints_to_log(logger):  # LeRobot prints where it loads the weights from
            policy = super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)
        if config.cpu_threads:
            torch.set_num_threads(config.cpu_threads)
        return policy

"""The layout network (a CNN per camera, conditioned on the instruction, read out by spatial soft-argmax) and
its safetensors save/load."""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from smolmem.errors import SmolMemError
from smolmem.paths import atomic_folder
from smolmem.schema import ENVIRONMENT_STATE_NAMES, GOAL_X, GOAL_XY, GOAL_Y, OBJECT_X, OBJECT_XY, OBJECT_Y, OBJECT_YAW, OBJECT_Z

logger = logging.getLogger(__name__)

PAD, UNK = "<pad>", "<unk>"
YAW_CROPS = {"top": 16}  # camera -> side in pixels of the window the cube's yaw is read from (see CropReader)
# The pixel-sized defaults (YAW_CROPS, windows, shifts, patches) are for cameras of this size; other sizes scale
# them (`at_image_size`), so that a window covers the same part of the table at any resolution
REFERENCE_IMAGE_SIZE = 128
# what the network regresses: the yaw as (sin 4·yaw, cos 4·yaw), because a cube looks the same every 90°
TARGET_NAMES = ["object.x", "object.y", "object.z", "object.sin4yaw", "object.cos4yaw", "goal.x", "goal.y"]


def at_image_size(px: float, image_size: int) -> int:
    """A pixel-sized default for REFERENCE_IMAGE_SIZE cameras, in pixels of an `image_size` camera (at least 1)."""
    return max(1, round(px * image_size / REFERENCE_IMAGE_SIZE))


def words(instruction: str) -> list[str]:
    return re.findall(r"[a-z]+", instruction.lower())


@dataclass
class LayoutPerceptionConfig:
    """Everything needed to rebuild a trained network: its inputs, sizes, vocabulary and label statistics."""

    cameras: list[str] = field(default_factory=lambda: ["top", "wrist"])
    image_size: int = 128
    channels: int = 32
    keypoints: int = 16
    word_dim: int = 32
    text_dim: int = 64
    max_words: int = 16
    # camera -> side in pixels of the window, around where keypoint 0 (the named object) is, from which the
    # yaw is read at full resolution; {} reads it from the keypoints alone, as models saved before the window existed do
    yaw_crops: dict[str, int] = field(default_factory=lambda: dict(YAW_CROPS))
    # the window reader's last map is pooled to yaw_pool x yaw_pool cells: 2 kept too little of which way a 4-pixel
    # cube is turned, and on one seed in three its yaw stayed at the mean (models saved before the field: 2)
    yaw_pool: int = 4
    # camera -> factor its stem's image is average-pooled by before the convolutions ({}: every camera at full
    # resolution). With a calibrated camera every output comes from that camera (x, y by geometry, the yaw from its
    # window): the others' stems only teach the shared instruction encoder, which a wrist stem does about as well
    # from a quarter of the resolution at a sixteenth of its convolutions
    stem_pool: dict[str, int] = field(default_factory=dict)
    vocab: list[str] = field(default_factory=lambda: [PAD, UNK])
    target_mean: list[float] = field(default_factory=lambda: [0.0] * len(TARGET_NAMES))
    target_std: list[float] = field(default_factory=lambda: [1.0] * len(TARGET_NAMES))
    task: str = ""  # the twin task id it was trained on (informative)
    # A calibrated camera (a fixed camera whose pose and field of view are known): the object's and the goal's
    # (x, y) are where the rays through its keypoints 0 and 1 meet the planes at the heights `plane_z` (object,
    # goal), not a learnt regression: geometry needs no layouts to generalise from. {"camera": "top",
    # "pos": [x, y, z], "xmat": [9 values, camera axes as columns], "fovy": degrees}; None: the head regresses them
    calibrated: dict | None = None
    plane_z: list[float] = field(default_factory=lambda: [0.0, 0.0])
    # With a calibrated camera: side in pixels of a full-resolution window, around where keypoint 0 peaks, in
    # which the named object is found again (ObjectLocator) before its ray is cast; 0: the peak alone
    locate_px: int = 0
    # With a calibrated camera: the keypoints find the object itself, which sat this far (metres) in front of the
    # grasp point along the jaw heading (between the open jaws); the grasp point is placed that far back along the
    # perceived heading. 0: the keypoints find the grasp point
    object_ahead: float = 0.0
    # With a calibrated camera: where its calibration puts the arm's tool centre point at an episode's first frame
    # (the recording's start pose), in [-1, 1]. Keypoint 2 finds the tool in the image, and the object's and
    # goal's points move by how far off it appears, up to `max_reference_px` (further: the arm is not in its start
    # pose, and nothing moves). None: the calibration is trusted as it is
    reference_uv: list[float] | None = None
    max_reference_px: float = 8.0
    # With a calibrated camera: at inference, its image is also read moved by this many whole pixels each way
    # (the 8 neighbours of no move) and the nine readings averaged (test-time augmentation; 0: read once)
    test_shift_px: int = 0
    # environment_state values that never varied in training (PickPlace's cube height at the first frame), predicted
    # exactly: a policy's normaliser divides them by a standard deviation of ~1e-10, so any error would explode
    constant_state: list[float | None] = field(default_factory=lambda: [None] * len(ENVIRONMENT_STATE_NAMES))

    @classmethod
    def from_saved(cls, raw: dict) -> LayoutPerceptionConfig:
        """The config a saved perception was built with (its config.json, or the settings a policy checkpoint keeps),
        the fields it was saved before filled in as they were then."""
        raw = {k: v for k, v in raw.items() if k not in ("type", "state_names")}
        raw.setdefault("yaw_crops", {})  # saved before the yaw window existed
        raw.setdefault("yaw_pool", 2)  # saved before the window's pooling was a setting
        return cls(**raw)

    def fix_constants(self, state: np.ndarray) -> np.ndarray:
        for i, value in enumerate(self.constant_state):
            if value is not None:
                state[..., i] = value
        return state

    def token_ids(self, instruction: str) -> list[int]:
        index = {w: i for i, w in enumerate(self.vocab)}
        ids = [index.get(w, 1) for w in words(instruction)][: self.max_words]
        return ids or [1]


def encode_targets(state: np.ndarray) -> np.ndarray:
    """environment_state rows (N, 6) -> regression targets (N, 7)."""
    yaw = state[:, OBJECT_YAW] * 4
    return np.stack([state[:, OBJECT_X], state[:, OBJECT_Y], state[:, OBJECT_Z], np.sin(yaw), np.cos(yaw),
                     state[:, GOAL_X], state[:, GOAL_Y]], axis=1).astype(np.float32)


def decode_targets(targets: np.ndarray) -> np.ndarray:
    """Regression outputs (N, 7) -> environment_state rows (N, 6)."""
    yaw = np.arctan2(targets[:, 3], targets[:, 4]) / 4
    return np.stack([targets[:, 0], targets[:, 1], targets[:, 2], yaw, targets[:, 5], targets[:, 6]],
                    axis=1).astype(np.float32)


def shift_image(image: Tensor, dx: int, dy: int) -> Tensor:
    """(..., H, W) image whose content moves right by `dx` and down by `dy` whole pixels, edges replicated."""
    pad = max(abs(dx), abs(dy))
    if not pad:
        return image
    h, w = image.shape[-2:]
    padded = nn.functional.pad(image, (pad, pad, pad, pad), mode="replicate")
    return padded[..., pad - dy: pad - dy + h, pad - dx: pad - dx + w]


def grid_coordinates(size: int, device=None, dtype=None) -> Tensor:
    """The [-1, 1] image coordinate of each of `size` feature cells (their centres)."""
    return (torch.arange(size, device=device, dtype=dtype) * 2 + 1) / size - 1


def spatial_soft_argmax(logits: Tensor, features: Tensor) -> tuple[Tensor, Tensor]:
    """(B, K, H, W) score maps over (B, C, H, W) features -> expected (x, y) in [-1, 1] (B, K, 2) and the
    expected feature there (B, K, C)."""
    b, k, h, w = logits.shape
    prob = logits.flatten(2).softmax(-1)
    return expected_xy(prob.view(b, k, h, w)), torch.einsum("bkn,bcn->bkc", prob, features.flatten(2))


def expected_xy(prob: Tensor) -> Tensor:
    """(..., H, W) probability maps -> (..., 2) expected (x, y) in [-1, 1]."""
    h, w = prob.shape[-2:]
    return torch.stack([(prob.sum(-2) * grid_coordinates(w, prob.device, prob.dtype)).sum(-1),
                        (prob.sum(-1) * grid_coordinates(h, prob.device, prob.dtype)).sum(-1)], dim=-1)


def peak_point(logits: Tensor, radius: int = 3) -> Tensor:
    """(B, H, W) score maps -> (B, 2) (x, y) in [-1, 1]: the soft-argmax within `radius` cells of the best cell.
    Over the whole map, the probability spread far from the peak pulls the point towards the image centre (a
    median 2.9 px off the cube in the top camera, against 0.8 px this way)."""
    b, h, w = logits.shape
    best = logits.flatten(1).argmax(-1)
    rows = (torch.arange(h, device=logits.device)[None, :] - (best // w)[:, None]).abs() <= radius
    cols = (torch.arange(w, device=logits.device)[None, :] - (best % w)[:, None]).abs() <= radius
    near = rows[:, :, None] & cols[:, None, :]
    return expected_xy(logits.masked_fill(~near, float("-inf")).flatten(1).softmax(-1).view(b, h, w))


def ray_plane_xy(uv: Tensor, camera: dict, z: float) -> Tensor:
    """(B, 2) image points (u right, v down, in [-1, 1]) of a calibrated camera -> (B, 2) world (x, y) where their
    rays meet the plane at height `z` (the inverse of `smolmem.perception.data.project`)."""
    rot = torch.tensor(camera["xmat"], dtype=uv.dtype, device=uv.device).view(3, 3)
    pos = torch.tensor(camera["pos"], dtype=uv.dtype, device=uv.device)
    focal = 1.0 / math.tan(math.radians(camera["fovy"]) / 2)
    local = torch.stack([uv[:, 0] / focal, -uv[:, 1] / focal, -torch.ones_like(uv[:, 0])], dim=-1)
    direction = local @ rot.T
    t = (z - pos[2]) / direction[:, 2]
    return pos[:2] + t[:, None] * direction[:, :2]


class CameraStem(nn.Module):
    """128 px -> 32×32 features, modulated by the instruction (FiLM), -> K keypoints.

    Each keypoint's score map is a fixed 1×1 filter plus one whose weights the instruction writes, so "the red
    cube" can select red pixels directly: a fixed filter cannot tell the named cube from the distractor.
    """

    def __init__(self, channels: int, keypoints: int, text_dim: int):
        super().__init__()
        c = channels
        self.keypoints = keypoints
        self.early = nn.Sequential(
            nn.Conv2d(3, c // 2, 5, stride=2, padding=2), nn.GroupNorm(4, c // 2), nn.ReLU(),
            nn.Conv2d(c // 2, c, 3, stride=2, padding=1), nn.GroupNorm(4, c), nn.ReLU(),
            nn.Conv2d(c, c, 3, padding=1), nn.GroupNorm(4, c), nn.ReLU())
        self.film = nn.Linear(text_dim, 2 * c)
        self.late = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU())
        self.fixed = nn.Conv2d(c, keypoints, 1)
        self.query = nn.Linear(text_dim, keypoints * c)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, image: Tensor, text: Tensor) -> tuple[Tensor, Tensor]:
        """Keypoints (B, K, 2 + C): each one's (x, y) and the feature there; and the score maps (B, K, H, W)."""
        x = self.early(image)
        gamma, beta = self.film(text)[:, :, None, None].chunk(2, dim=1)
        x = self.late(x * (1 + gamma) + beta)
        query = self.query(text).view(len(text), self.keypoints, -1)
        logits = self.fixed(x) + torch.einsum("bchw,bkc->bkhw", x, query)
        xy, feat = spatial_soft_argmax(logits, x)
        return torch.cat([xy, feat], dim=-1), logits


class CropReader(nn.Module):
    """A full-resolution window around a point of the image -> features. The cube's yaw needs its own pixels:
    the stems' 4x-downsampled features keep where a 4-pixel cube is but not which way it is turned (with them
    alone the yaw came out as its mean, 26 deg RMS; from a 16-pixel window of the top camera, ~4 deg)."""

    def __init__(self, size: int, image_size: int, dim: int = 64, pool: int = 4):
        super().__init__()
        self.size, self.scale, self.dim = size, size / image_size, dim
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(), nn.AdaptiveAvgPool2d(pool), nn.Flatten(),
            nn.Linear(64 * pool * pool, dim), nn.ReLU())

    def forward(self, image: Tensor, centre: Tensor) -> Tensor:
        """image (B, 3, H, W), centre (B, 2) as (x, y) in [-1, 1] -> (B, dim)."""
        theta = torch.zeros(len(image), 2, 3, dtype=image.dtype, device=image.device)
        theta[:, 0, 0] = theta[:, 1, 1] = self.scale
        theta[:, :, 2] = centre
        grid = nn.functional.affine_grid(theta, [len(image), 3, self.size, self.size], align_corners=False)
        return self.net(nn.functional.grid_sample(image, grid, align_corners=False))


class ObjectLocator(nn.Module):
    """The named object's point, found again in a full-resolution window around a first guess. The stems' score
    maps are 4x downsampled: one cell of the top camera is ~1.8 cm of table, and their peak lands on a cell,
    where a grasp needs well under one. A few full-resolution convolutions, modulated by the instruction as the
    stems are, score each pixel of the window; the soft-argmax over it moves the guess."""

    def __init__(self, size: int, image_size: int, text_dim: int, channels: int = 16):
        super().__init__()
        c = channels
        self.size, self.scale = size, size / image_size
        self.net = nn.Sequential(nn.Conv2d(3, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, c, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(c, c, 3, padding=1), nn.ReLU())
        self.film = nn.Linear(text_dim, 2 * c)
        self.fixed = nn.Conv2d(c, 1, 1)
        self.query = nn.Linear(text_dim, c)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, image: Tensor, centre: Tensor, text: Tensor) -> Tensor:
        """image (B, 3, H, W) in [-1, 1], centre (B, 2) and the result as (x, y) in [-1, 1] image units."""
        theta = torch.zeros(len(image), 2, 3, dtype=image.dtype, device=image.device)
        theta[:, 0, 0] = theta[:, 1, 1] = self.scale
        theta[:, :, 2] = centre
        grid = nn.functional.affine_grid(theta, [len(image), 3, self.size, self.size], align_corners=False)
        x = self.net(nn.functional.grid_sample(image, grid, align_corners=False))
        gamma, beta = self.film(text)[:, :, None, None].chunk(2, dim=1)
        x = x * (1 + gamma) + beta
        logits = self.fixed(x)[:, 0] + torch.einsum("bchw,bc->bhw", x, self.query(text))
        prob = logits.flatten(1).softmax(-1).view_as(logits)
        return centre + expected_xy(prob) * self.scale


class LayoutPerception(nn.Module):
    """Images (uint8 NHWC per camera) + instruction -> the twin's layout environment_state."""

    def __init__(self, config: LayoutPerceptionConfig):
        super().__init__()
        self.config = config
        c = config
        self.embed = nn.Embedding(len(c.vocab), c.word_dim, padding_idx=0)
        self.text = nn.GRU(c.word_dim, c.text_dim // 2, batch_first=True, bidirectional=True)
        self.stems = nn.ModuleDict({cam: CameraStem(c.channels, c.keypoints, c.text_dim) for cam in c.cameras})
        self.head = nn.Sequential(nn.Linear(len(c.cameras) * c.keypoints * (2 + c.channels) + c.text_dim, 256), nn.ReLU(),
                                  nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, len(TARGET_NAMES)))
        unknown = sorted(set(c.yaw_crops) - set(c.cameras))
        if unknown:
            raise SmolMemError(f"the yaw is read from camera(s) {unknown}, which the perception does not see "
                               f"(its cameras: {c.cameras})")
        pooled = sorted(set(c.stem_pool) - set(c.cameras))
        if pooled or any(int(k) < 1 for k in c.stem_pool.values()):
            raise SmolMemError(f"stem_pool {c.stem_pool} must map camera(s) the perception sees ({c.cameras}) to "
                               "factors of at least 1")
        self.crops = nn.ModuleDict({cam: CropReader(px, c.image_size, pool=c.yaw_pool) for cam, px in c.yaw_crops.items()})
        if self.crops:
            width = sum(crop.dim + 2 for crop in self.crops.values())  # each window's features and its centre
            self.yaw_head = nn.Sequential(nn.Linear(width, 128), nn.ReLU(), nn.Linear(128, 2))
        self.locator = ObjectLocator(c.locate_px, c.image_size, c.text_dim) if c.calibrated and c.locate_px else None
        self.tool_locator = (ObjectLocator(c.locate_px, c.image_size, c.text_dim)
                             if self.locator is not None and c.reference_uv is not None else None)
        self.register_buffer("mean", torch.tensor(c.target_mean, dtype=torch.float32), persistent=False)
        self.register_buffer("std", torch.tensor(c.target_std, dtype=torch.float32), persistent=False)

    def encode_text(self, token_ids: Tensor, lengths: Tensor) -> Tensor:
        packed = nn.utils.rnn.pack_padded_sequence(self.embed(token_ids), lengths.cpu(), batch_first=True,
                                                   enforce_sorted=False)
        _, h = self.text(packed)  # (2, B, text_dim / 2): the last state of each direction
        return torch.cat([h[0], h[1]], dim=-1)

    def forward(self, images: dict[str, Tensor], token_ids: Tensor, lengths: Tensor, return_maps: bool = False,
                crop_centres: dict[str, Tensor] | None = None, references: Tensor | None = None,
                shift: Tensor | None = None) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        """Normalised targets (B, 7) from float images (B, 3, H, W) in [0, 1]; with `return_maps`, also each
        camera's keypoint score maps (keypoint 0 is trained onto the object, 1 onto the goal, 2 onto the arm's tool
        when the perception corrects its calibration by it). The yaw windows sit where keypoint 0 peaks, or at
        `crop_centres` (B, 2 per camera; NaN rows: the peak). `references` (B, 2): where the calibration puts the
        tool in each image (training frames; default: `reference_uv`). `shift` (B, 2), in [-1, 1] image units: how
        far the calibrated camera's image was moved (test-time augmentation); its points are moved back."""
        text = self.encode_text(token_ids, lengths)
        points, maps, seen, located, tool = [], {}, [], None, None
        geometric = self.config.calibrated["camera"] if self.config.calibrated else None
        for cam in self.config.cameras:
            image = images[cam] * 2 - 1
            pool = self.config.stem_pool.get(cam, 1)
            keypoints, maps[cam] = self.stems[cam](nn.functional.avg_pool2d(image, pool) if pool > 1 else image, text)
            points.append(keypoints.flatten(1))
            if cam in self.crops or (cam == geometric and self.locator is not None):
                centre = peak_point(maps[cam][:, 0].detach())
                if crop_centres is not None and cam in crop_centres:  # training: where the object truly is
                    given = crop_centres[cam]
                    centre = torch.where(torch.isnan(given), centre, given)
                if cam in self.crops:
                    seen += [self.crops[cam](image, centre), centre]
                if cam == geometric and self.locator is not None:
                    located = self.locator(image, centre, text)
                if cam == geometric and self.tool_locator is not None:
                    tool = self.tool_locator(image, peak_point(maps[cam][:, 2].detach()), text)
        out = self.head(torch.cat([*points, text], dim=-1))
        if self.crops:
            yaw = TARGET_NAMES.index("object.sin4yaw")
            out = torch.cat([out[:, :yaw], self.yaw_head(torch.cat(seen, dim=-1)), out[:, yaw + 2:]], dim=-1)
        if self.config.calibrated:
            out = self._place_by_geometry(out, maps[geometric], located, references, tool, shift)
        return (out, maps) if return_maps else out

    def averaged(self, images: dict[str, Tensor], token_ids: Tensor, lengths: Tensor) -> Tensor:
        """Normalised targets (B, 7) as `forward` gives them, averaged over the calibrated camera's image moved by
        `test_shift_px` each way (`forward` alone when that is 0 or no camera is calibrated)."""
        px = self.config.test_shift_px
        if not px or not self.config.calibrated:
            return self(images, token_ids, lengths)
        cam, size, b = self.config.calibrated["camera"], self.config.image_size, len(token_ids)
        shifts = [(dx, dy) for dy in (-px, 0, px) for dx in (-px, 0, px)]
        # one batch of the nine readings (the stems' GroupNorm is per sample), shift-major
        batch = {c: x.repeat(len(shifts), *[1] * (x.dim() - 1)) for c, x in images.items() if c != cam}
        batch[cam] = torch.cat([shift_image(images[cam], dx, dy) for dx, dy in shifts])
        moved = torch.tensor(shifts, dtype=images[cam].dtype).mul(2 / size).repeat_interleave(b, dim=0)
        out = self(batch, token_ids.repeat(len(shifts), 1), lengths.repeat(len(shifts)), shift=moved)
        return out.view(len(shifts), b, -1).mean(0)

    def camera_offset(self, maps: Tensor, references: Tensor | None = None, tool: Tensor | None = None) -> Tensor:
        """(B, 2) how far from where the calibration puts it the arm's tool appears (`tool`, where the locator found
        it, or keypoint 2 of the calibrated camera's score maps `maps`), in [-1, 1] image units; zero where that is
        implausibly far, or unknown."""
        if references is None:
            references = torch.tensor(self.config.reference_uv, dtype=maps.dtype, device=maps.device).expand(
                len(maps), 2)
        offset = (peak_point(maps[:, 2]) if tool is None else tool) - references
        far = offset.abs().amax(-1) * self.config.image_size / 2 > self.config.max_reference_px
        return torch.where((far | torch.isnan(offset).any(-1))[:, None], torch.zeros_like(offset), offset)

    def object_to_grasp(self, xy: Tensor, normalised: Tensor) -> Tensor:
        """(B, 2) world (x, y) of the object -> of the grasp point: `object_ahead` back along the heading that the
        normalised outputs' (or targets') yaw columns hold."""
        if not self.config.object_ahead:
            return xy
        i = TARGET_NAMES.index("object.sin4yaw")
        sin4, cos4 = (normalised[:, i:i + 2] * self.std[i:i + 2] + self.mean[i:i + 2]).unbind(-1)
        yaw = torch.atan2(sin4, cos4) / 4
        return xy - self.config.object_ahead * torch.stack([torch.cos(yaw), torch.sin(yaw)], dim=-1)

    def _place_by_geometry(self, out: Tensor, maps: Tensor, located: Tensor | None = None,
                           references: Tensor | None = None, tool: Tensor | None = None,
                           shift: Tensor | None = None) -> Tensor:
        """Normalised outputs with the object's and the goal's (x, y) from the calibrated camera's keypoints (the
        object's: where the locator found it, when there is one), moved by the camera's offset the arm shows."""
        cam = self.config.calibrated
        uv = [peak_point(maps[:, 0]) if located is None else located, peak_point(maps[:, 1])]
        if shift is not None:  # where the points are in the image as it was taken
            uv = [point - shift for point in uv]
            tool = (peak_point(maps[:, 2]) if tool is None else tool) - shift
        if self.config.reference_uv is not None:
            offset = self.camera_offset(maps, references, tool)
            uv = [point - offset for point in uv]
        where = [ray_plane_xy(uv[k], cam, self.config.plane_z[k]) for k in (0, 1)]
        where[0] = self.object_to_grasp(where[0], out)
        out = out.clone()
        for k, name in enumerate(("object", "goal")):
            i = TARGET_NAMES.index(f"{name}.x")
            out[:, i:i + 2] = (where[k] - self.mean[i:i + 2]) / self.std[i:i + 2]
        return out

    def batch_tokens(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        ids = [self.config.token_ids(s) for s in instructions]
        out = torch.zeros(len(ids), max(map(len, ids)), dtype=torch.long)
        for i, row in enumerate(ids):
            out[i, : len(row)] = torch.tensor(row)
        return out, torch.tensor([len(r) for r in ids])

    @torch.no_grad()
    def predict(self, images: dict[str, np.ndarray], instruction: str) -> np.ndarray:
        """One frame's cameras (H, W, 3 uint8 each) and instruction -> float32[6] in ENVIRONMENT_STATE_NAMES order."""
        missing = [c for c in self.config.cameras if c not in images]
        if missing:
            raise SmolMemError(f"the layout perception reads camera(s) {missing}; the frame has {sorted(images)}")
        self.eval()
        tensors = {}
        for cam in self.config.cameras:
            img = np.asarray(images[cam])
            if img.shape != (self.config.image_size, self.config.image_size, 3):
                raise SmolMemError(f"the layout perception was trained on {self.config.image_size}-pixel "
                                   f"images; camera {cam!r} gives {img.shape}: render the twin at that size")
            tensors[cam] = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255
        unknown = sorted(set(words(instruction)) - set(self.config.vocab))
        if unknown:
            logger.warning("the layout perception never saw the word(s) %s in training; it reads them as unknown",
                           unknown)
        ids, lengths = self.batch_tokens([instruction])
        out = self.averaged(tensors, ids, lengths) * self.std + self.mean
        return self.config.fix_constants(decode_targets(out.numpy()))[0]

    def save(self, folder: str | Path) -> Path:
        """Write config.json + model.safetensors to a temporary folder, then move it into place."""
        from safetensors.torch import save_file

        folder = Path(folder)
        with atomic_folder(folder) as tmp:
            (tmp / "config.json").write_text(json.dumps({"type": "smolmem_layout_perception",
                                                         "state_names": ENVIRONMENT_STATE_NAMES,
                                                         **asdict(self.config)}, indent=2))
            save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(tmp / "model.safetensors"))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> LayoutPerception:
        from safetensors.torch import load_file

        folder = Path(folder)
        cfg_path, weights = folder / "config.json", folder / "model.safetensors"
        if not cfg_path.is_file() or not weights.is_file():
            raise SmolMemError(f"{folder} is not a layout perception (it needs config.json and model.safetensors, "
                               "as `smolmem perception train` writes them)")
        raw = json.loads(cfg_path.read_text())
        if raw.pop("type", None) != "smolmem_layout_perception":
            raise SmolMemError(f"{cfg_path} is not a smolmem layout perception config")
        try:
            model = cls(LayoutPerceptionConfig.from_saved(raw))
            model.load_state_dict(load_file(str(weights)))
        except Exception as err:  # a truncated file, weights of another shape, an unknown config key
            raise SmolMemError(f"the layout perception at {folder} cannot be loaded ({type(err).__name__}: "
                               f"{str(err).splitlines()[0][:200] if str(err) else ''}); train it again with "
                               "`smolmem perception train`") from err
        return model.eval()


def position_error_cm(pred: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """RMS errors of predicted against true environment_state rows: positions in cm, yaw in degrees (mod 90°)."""
    err = pred - true
    yaw = (err[:, OBJECT_YAW] + math.pi / 4) % (math.pi / 2) - math.pi / 4
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    return {"object_x_cm": 100 * rms(err[:, OBJECT_X]), "object_y_cm": 100 * rms(err[:, OBJECT_Y]),
            "object_xy_cm": 100 * rms(np.linalg.norm(err[:, OBJECT_XY], axis=1)),
            "object_yaw_deg": math.degrees(rms(yaw)),
            "goal_x_cm": 100 * rms(err[:, GOAL_X]), "goal_y_cm": 100 * rms(err[:, GOAL_Y]),
            "goal_xy_cm": 100 * rms(np.linalg.norm(err[:, GOAL_XY], axis=1))}

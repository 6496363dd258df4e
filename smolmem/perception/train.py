"""Trains a layout perception and measures it on held-out layouts (RMS error in cm): on twin renders labelled by
the simulator, or on a recorded dataset labelled by the arm's kinematics (what a real arm's recording holds)."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from smolmem.errors import SmolMemError
from smolmem.paths import write_atomic
from smolmem.perception import tuned
from smolmem.perception.data import LayoutFrames, dataset_frames, render_layouts
from smolmem.perception.model import (
    PAD,
    UNK,
    YAW_CROPS,
    LayoutPerception,
    LayoutPerceptionConfig,
    at_image_size,
    decode_targets,
    encode_targets,
    grid_coordinates,
    position_error_cm,
    shift_image,
    words,
)
from smolmem.schema import OBJECT_Z, task_id

logger = logging.getLogger(__name__)


# held-out yaw RMS above this share of the mean's: the window reader has not learnt the yaw (learnt: 0.15-0.45)
YAW_LEARNT = 0.6


@dataclass
class PerceptionTrainSpec:
    """What `smolmem perception train` renders, trains and writes."""

    output_dir: Path
    task: str = "PickPlace"
    robot: str = "so101"
    layouts: int = 8000
    val_layouts: int = 200
    # seeds far from the datasets' (0, 1, …) and the evaluations' (100000, …), so neither is trained on
    start_seed: int = 1_000_000
    val_seed: int = 2_000_000
    # batch 32 at a peak lr of 3e-3 fits best for the time (docs/twins.md): 4000 layouts, 1400 steps, 0.61 cm on the
    # cube against 1.09 cm at batch 64, lr 1e-3, 700 steps, each ~3 min on 2 cores
    steps: int = 3000
    batch_size: int = 32
    lr: float = 3e-3
    cameras: list[str] = field(default_factory=lambda: ["top", "wrist"])
    image_size: int = 128
    seed: int = 0
    eval_every: int = 500
    heatmap_weight: float = 0.1  # keypoints 0 and 1 are also taught where the object and the goal appear
    heatmap_sigma: float = 0.1  # the target's width, in [-1, 1] image units (~1.5 feature cells)
    # camera -> window side in pixels the yaw is read from (LayoutPerceptionConfig.yaw_crops); None: YAW_CROPS for
    # the cameras it trains on (the top one's 16 pixels at 128 px, scaled with the image), else the keypoints alone
    yaw_crops: dict[str, int] | None = None
    stem_pool: dict[str, int] = field(default_factory=dict)  # camera -> its stem's pooling (LayoutPerceptionConfig)
    # Learn from a recorded dataset instead of twin renders: its episodes' first frames, labelled by the arm's
    # kinematics (where the gripper closed and opened); `val_fraction` of its episodes are held out
    dataset_repo_id: str | None = None
    dataset_root: Path | None = None
    val_fraction: float = 0.1
    # With a dataset: the cameras' poses are known (a calibrated rig: the twin's camera model), so the heatmaps
    # and yaw windows are taught where the grasp and release points appear; without, they learn from the
    # regression alone
    calibrated_cameras: bool = False
    # With a dataset: besides each episode's first frame, every `frame_stride`-th frame before the gripper closes
    # (the same layout, the arm elsewhere), up to this many frames an episode (1: the first frame only)
    frames_per_episode: int = 1
    frame_stride: int = 4
    # With calibrated cameras: the object's and goal's (x, y) by ray-plane geometry through this camera's keypoints
    # (LayoutPerceptionConfig.calibrated); None: regressed by the head
    geometric_camera: str | None = "top"
    # With the geometric read-out: each training image of that camera is shifted by up to this many pixels, its
    # keypoint targets with it and its (x, y) labels to where the shifted points' rays meet the table (a camera
    # translated a little: new layouts for the detector out of the recorded ones); 0: off
    shift_px: int = 0
    # With the geometric read-out: side in pixels of the full-resolution window the object is found again in
    # (LayoutPerceptionConfig.locate_px); 0: off. Its training windows sit up to `locate_jitter_px` off the object
    # (None: 3 pixels of a 128-px camera, scaled with the image)
    locate_px: int = 0
    locate_jitter_px: float | None = None
    # With the geometric read-out: this share of training images of that camera has the object's patch swapped
    # with a patch of the same image elsewhere on the table, its keypoint target, yaw window and (x, y) label
    # moved with it (a new layout out of a recorded one: the recording's ~200 layouts are what the detector
    # overfits to); 0: off
    relocate: float = 0.0
    # With calibrated cameras: the keypoints are taught the object itself, where it sat between the open jaws
    # (ArmKinematics.jaw_offset), not the grasp point beside it, which only the cube's yaw places
    find_object: bool = False
    # With calibrated cameras: keypoint 2 finds the arm's tool, whose image point the calibration predicts from the
    # joints, and the object's and goal's points are moved by how far off it appears (a camera knocked out of its
    # calibrated pose, or the twin's randomised one); False: off
    arm_reference: bool = False
    relocate_patch_px: int | None = None  # side of the patches `relocate` swaps (None: 13 px at 128 px, scaled)
    # With the geometric read-out: the whole-pixel shifts each way its image is also read with at run time, the
    # readings averaged (LayoutPerceptionConfig.test_shift_px); 0: read once
    test_shift_px: int = 0

    @property
    def from_recording(self) -> bool:
        return bool(self.dataset_repo_id or self.dataset_root)


def recording_spec(output_dir: Path, dataset_root: Path, repo_id: str | None = None, robot: str = "so101",
                   image_size: int = 128, calibrated: bool = True, **overrides) -> PerceptionTrainSpec:
    """A perception learnt from a recording labelled by `smolmem perception label`, with the settings chosen for
    it: with `calibrated` cameras (the twin's rig) the shift, relocation, object-finding, arm-reference and
    test-time-shift settings above; without, the regression alone. `overrides` that are not None replace
    any field."""
    settings = {"dataset_root": Path(dataset_root), "dataset_repo_id": repo_id, "robot": robot,
                "image_size": image_size, "calibrated_cameras": calibrated,
                "frames_per_episode": tuned.RECORDING_FRAMES_PER_EPISODE,
                "heatmap_weight": tuned.RECORDING_HEATMAP_WEIGHT if calibrated else tuned.RENDER_HEATMAP_WEIGHT}
    if calibrated:
        settings.update(shift_px=at_image_size(tuned.RECORDING_SHIFT_PX, image_size), relocate=tuned.RECORDING_RELOCATE,
                        find_object=tuned.RECORDING_FIND_OBJECT, arm_reference=tuned.RECORDING_ARM_REFERENCE,
                        locate_px=at_image_size(tuned.RECORDING_LOCATE_PX, image_size),
                        test_shift_px=tuned.RECORDING_TEST_SHIFT_PX, stem_pool=dict(tuned.RECORDING_STEM_POOL))
    unknown = set(overrides) - set(PerceptionTrainSpec.__dataclass_fields__)
    if unknown:
        raise TypeError(f"PerceptionTrainSpec has no field(s) {sorted(unknown)}")
    settings.update({k: v for k, v in overrides.items() if v is not None})
    return PerceptionTrainSpec(output_dir=Path(output_dir), **settings)


def heatmap_loss(maps: dict[str, torch.Tensor], points: dict[str, torch.Tensor], sigma: float) -> torch.Tensor:
    """Cross-entropy of keypoints 0 (object), 1 (goal) and, from a recording, 2 (the arm's tool centre point) of
    each camera against a Gaussian where that thing appears in the image (out of view: no loss). It gives the
    score maps a gradient at the right cell from the first step; through the soft-argmax alone a 4-pixel cube gets
    almost none."""
    losses = []
    for cam, logits in maps.items():
        h, w = logits.shape[-2:]
        uv = points[cam]  # (B, 2 things, 2)
        visible = ~torch.isnan(uv).any(-1)
        uv = torch.nan_to_num(uv)
        gx, gy = grid_coordinates(w), grid_coordinates(h)
        d2 = (gx.view(1, 1, 1, w) - uv[..., 0, None, None]) ** 2 + (gy.view(1, 1, h, 1) - uv[..., 1, None, None]) ** 2
        target = torch.softmax(-d2.flatten(2) / (2 * sigma**2), dim=-1)
        ce = -(target * logits[:, :uv.shape[1]].flatten(2).log_softmax(-1)).sum(-1)
        losses.append((ce * visible).sum() / visible.sum().clamp(min=1))
    return torch.stack(losses).mean()


def _tensors(frames: LayoutFrames, index: np.ndarray, cameras: list[str]) -> dict[str, torch.Tensor]:
    return {c: torch.from_numpy(frames.images[c][index]).permute(0, 3, 1, 2).float() / 255 for c in cameras}


@torch.no_grad()
def predict_targets(model: LayoutPerception, frames: LayoutFrames, batch: int = 128) -> np.ndarray:
    """Predicted regression targets (N, 7), in their own units, for a set of frames (several perceptions'
    predictions average here; the yaw only as its sine and cosine)."""
    model.eval()
    out = []
    for start in range(0, len(frames), batch):
        index = np.arange(start, min(start + batch, len(frames)))
        ids, lengths = model.batch_tokens([frames.instructions[i] for i in index])
        pred = model.averaged(_tensors(frames, index, model.config.cameras), ids, lengths) * model.std + model.mean
        out.append(pred.numpy())
    return np.concatenate(out)


def predict_frames(model: LayoutPerception, frames: LayoutFrames, batch: int = 128) -> np.ndarray:
    """Predicted environment_state rows (N, 6) for a set of frames."""
    return model.config.fix_constants(decode_targets(predict_targets(model, frames, batch)))


def train_layout_perception(spec: PerceptionTrainSpec) -> dict:
    """Render, train, measure, save; returns the report that is also written as perception_report.json."""
    if not spec.from_recording and spec.layouts < spec.batch_size:
        raise SmolMemError(f"--layouts ({spec.layouts}) must be at least the batch size ({spec.batch_size})")
    out = Path(spec.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(spec.seed)
    rng = np.random.default_rng(spec.seed)
    start = time.perf_counter()
    train_ahead, first_frames = 0.0, None
    if spec.from_recording:
        train, val, train_ahead, first_frames = recorded_frames(spec)
    else:
        train = render_layouts(spec.task, spec.robot, list(range(spec.start_seed, spec.start_seed + spec.layouts)),
                               spec.cameras, spec.image_size, desc="render training layouts")
        val = render_layouts(spec.task, spec.robot, list(range(spec.val_seed, spec.val_seed + spec.val_layouts)),
                             spec.cameras, spec.image_size, desc="render held-out layouts")
    render_s = time.perf_counter() - start
    if len(train) < spec.batch_size:
        raise SmolMemError(f"{len(train)} training layouts is fewer than the batch size ({spec.batch_size}): record "
                           "more episodes or lower --batch-size")

    targets = encode_targets(train.states)
    vocab = [PAD, UNK, *sorted({w for s in train.instructions for w in words(s)})]
    located = train.image_points is not None
    yaw_crops = spec.yaw_crops if spec.yaw_crops is not None else {
        cam: at_image_size(px, spec.image_size) for cam, px in YAW_CROPS.items() if cam in spec.cameras and located}
    config = LayoutPerceptionConfig(cameras=list(spec.cameras), image_size=spec.image_size, vocab=vocab,
                                    yaw_crops=yaw_crops,
                                    stem_pool={c: k for c, k in spec.stem_pool.items() if c in spec.cameras},
                                    target_mean=targets.mean(0).tolist(),
                                    target_std=np.maximum(targets.std(0), 1e-3).tolist(),
                                    task=task_id(spec.robot, spec.task),
                                    constant_state=[float(np.median(col)) if col.std() < 1e-6 else None
                                                    for col in train.states.T])
    if spec.from_recording and spec.calibrated_cameras and spec.geometric_camera:
        config.calibrated = camera_model(spec.robot, spec.geometric_camera)
        config.plane_z = [float(np.median(train.states[:, OBJECT_Z])), 0.0]  # the grasp point's height; the table
        config.locate_px = spec.locate_px
        config.max_reference_px = float(at_image_size(config.max_reference_px, spec.image_size))
        config.test_shift_px = spec.test_shift_px
        config.object_ahead = train_ahead if spec.find_object else 0.0
        if spec.arm_reference:
            first = train.image_points[spec.geometric_camera][first_frames, 2]
            config.reference_uv = np.nanmedian(first, axis=0).tolist()
    model = LayoutPerception(config)
    table = object_region(train, config) if config.calibrated else None
    norm_targets = torch.from_numpy((targets - targets.mean(0)) / np.array(config.target_std, dtype=np.float32))
    ids, lengths = model.batch_tokens(train.instructions)
    optim = torch.optim.AdamW(model.parameters(), lr=spec.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(optim, max_lr=spec.lr, total_steps=spec.steps, pct_start=0.05)
    curve: list[dict] = []
    t0 = time.perf_counter()
    jitter = ((at_image_size(3, spec.image_size) if spec.locate_jitter_px is None else spec.locate_jitter_px)
              if model.locator is not None else at_image_size(1, spec.image_size))
    patch = at_image_size(13, spec.image_size) if spec.relocate_patch_px is None else spec.relocate_patch_px
    bar = tqdm(range(1, spec.steps + 1), desc="train layout perception", unit="step")
    for step in bar:
        model.train()
        index = rng.choice(len(train), size=spec.batch_size, replace=False)
        batch_ids = ids[index][:, : int(lengths[index].max())]
        # the yaw windows sit on the object, ~1 px off as at inference, from the first step (from where keypoint
        # 0 peaks, before it has learned to, they see no cube and the yaw never gets learned)
        # (the locator's window, as far off as the stem's peak can be, so that it learns to move towards the object)
        windows = set(model.crops) | ({config.calibrated["camera"]} if model.locator is not None else set())
        centres = {c: torch.from_numpy(train.image_points[c][index, 0]
                                       + rng.normal(0, 2 * jitter / spec.image_size, (len(index), 2))
                                       .astype(np.float32))
                   for c in windows} if located else None
        images = _tensors(train, index, spec.cameras)
        points = {c: torch.from_numpy(train.image_points[c][index]) for c in spec.cameras} if located else None
        batch_targets = norm_targets[index]
        if spec.shift_px and config.calibrated:
            images, points, batch_targets, centres = shift_calibrated(model, images, points, batch_targets, centres,
                                                                      spec.shift_px, rng)
        if spec.relocate and config.calibrated:
            images, points, batch_targets, centres = relocate_object(model, images, points, batch_targets, centres,
                                                                     spec.relocate, patch, table, rng)
        references = points[config.calibrated["camera"]][:, 2] if config.reference_uv is not None else None
        pred, maps = model(images, batch_ids, lengths[index], return_maps=True, crop_centres=centres,
                           references=references)
        regression = torch.nn.functional.smooth_l1_loss(pred, batch_targets, beta=0.1)
        where = heatmap_loss(maps, points, spec.heatmap_sigma) if located else torch.zeros(())
        loss = regression + spec.heatmap_weight * where
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        sched.step()
        if step % 50 == 0:
            bar.set_postfix(regression=f"{regression.item():.4f}", heatmap=f"{where.item():.3f}")
        if step % spec.eval_every == 0 or step == spec.steps:
            err = position_error_cm(predict_frames(model, val), val.states)
            curve.append({"step": step, "regression_loss": float(regression.item()),
                          "heatmap_loss": float(where.item()), **err})
            logger.info("step %d: held-out object %.2f cm, goal %.2f cm", step, err["object_xy_cm"],
                        err["goal_xy_cm"])
    train_s = time.perf_counter() - t0
    model.save(out / "model")

    fit = _take(train, np.arange(min(500, len(train))))
    mean_state = np.repeat(train.states.mean(0, keepdims=True), len(val), axis=0)
    report = {
        "spec": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(spec).items()},
        "held_out": position_error_cm(predict_frames(model, val), val.states),
        "training_fit": position_error_cm(predict_frames(model, fit), fit.states),
        "predicting_the_mean": position_error_cm(mean_state, val.states),
        "curve": curve,
        "render_s": render_s, "train_s": train_s, "step_s": train_s / spec.steps,
        "training_frames": len(train), "held_out_layouts": len(val),
        "parameters": sum(p.numel() for p in model.parameters()),
        "model": str(out / "model"),
    }
    write_atomic(out / "perception_report.json", json.dumps(report, indent=2))
    held, mean = report["held_out"]["object_yaw_deg"], report["predicting_the_mean"]["object_yaw_deg"]
    if model.crops and held > YAW_LEARNT * mean:
        logger.warning("the cube's yaw was not learnt: %.0f deg RMS on the held-out episodes, against %.0f deg for "
                       "its mean; a policy told it will grasp across the cube. Train again with another --seed or "
                       "more --steps", held, mean)
    return report


def recorded_frames(spec: PerceptionTrainSpec) -> tuple[LayoutFrames, LayoutFrames, float, np.ndarray]:
    """A dataset's labelled first frames, split by episode into training and held-out layouts, how far in front
    of the grasp point the object sat (the training episodes' median; 0 unless `spec.find_object`) and which
    training rows are episodes' first frames."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.perception.kinematic import ArmKinematics, dataset_layouts

    dataset = LeRobotDataset(spec.dataset_repo_id or "local/dataset", root=spec.dataset_root)
    size = dataset.meta.features.get(f"observation.images.{spec.cameras[0]}", {}).get("shape", [None])[0]
    if size is not None and size != spec.image_size:
        raise SmolMemError(f"the dataset's images are {size} px; the perception is set to {spec.image_size}: pass "
                           f"--image-size {size}")
    labels = dataset_layouts(dataset, spec.robot)
    episodes = np.array(sorted(labels.layouts))
    order = np.random.default_rng(spec.seed).permutation(len(episodes))
    held = max(1, round(spec.val_fraction * len(episodes)))
    val_eps, train_eps = set(episodes[order[:held]].tolist()), set(episodes[order[held:]].tolist())
    kinematics = ArmKinematics(spec.robot) if spec.calibrated_cameras else None
    per_episode = {ep: list(range(0, labels.grasps[ep], spec.frame_stride))[: spec.frames_per_episode]
                   for ep in train_eps}
    ahead = float(np.median([labels.jaw_offsets[e] for e in train_eps])) if spec.find_object and kinematics else 0.0
    train = dataset_frames(dataset, {e: labels.layouts[e] for e in train_eps}, spec.cameras, kinematics,
                           frames=per_episode, object_ahead=ahead)
    val = dataset_frames(dataset, {e: labels.layouts[e] for e in val_eps}, spec.cameras, kinematics,
                         object_ahead=ahead)
    firsts = np.array([t == 0 for ep in sorted(train_eps) for t in (per_episode.get(ep) or [0])])
    return train, val, ahead, firsts


def shift_calibrated(model: LayoutPerception, images: dict[str, torch.Tensor], points: dict[str, torch.Tensor],
                     targets: torch.Tensor, centres: dict[str, torch.Tensor] | None, max_px: int,
                     rng: np.random.Generator):
    """Shift each sample's image of the calibrated camera by whole pixels (edges replicated), its keypoint targets
    and yaw-window centre with it, and its object and goal (x, y) targets to where the shifted points' rays meet
    their planes. A sample whose object or goal would leave the image stays as it was."""
    from smolmem.perception.model import TARGET_NAMES, ray_plane_xy

    cfg = model.config
    cam = cfg.calibrated["camera"]
    size = cfg.image_size
    uv = points[cam].clone()  # (B, 2 things, 2)
    shift = torch.from_numpy(rng.integers(-max_px, max_px + 1, size=(len(uv), 2))).float()
    moved = uv + shift[:, None] * 2 / size
    bad = torch.isnan(moved).any(-1).any(-1) | (moved.abs() > 0.95).any(-1).any(-1)
    shift[bad] = 0
    moved = uv + shift[:, None] * 2 / size
    out = torch.empty_like(images[cam])
    for i, (dx, dy) in enumerate(shift.long().tolist()):
        out[i] = shift_image(images[cam][i], dx, dy)
    targets = targets.clone()
    for k, name in enumerate(("object", "goal")):
        j = TARGET_NAMES.index(f"{name}.x")
        xy = ray_plane_xy(moved[:, k], cfg.calibrated, cfg.plane_z[k])
        if name == "object":
            xy = model.object_to_grasp(xy, targets)
        keep = ~bad
        targets[keep, j:j + 2] = ((xy - model.mean[j:j + 2]) / model.std[j:j + 2])[keep]
    centres = dict(centres or {})
    if cam in centres:
        centres[cam] = centres[cam] + shift * 2 / size
    return {**images, cam: out}, {**points, cam: moved}, targets, centres or None


def object_region(frames: LayoutFrames, config: LayoutPerceptionConfig) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) in pixels of the calibrated camera: where the recording's objects were (the part of the
    table the task places them on), within which relocated objects are put."""
    uv = frames.image_points[config.calibrated["camera"]][:, 0]
    uv = uv[~np.isnan(uv).any(-1)]
    px = (uv + 1) * config.image_size / 2 - 0.5
    lo, hi = np.floor(px.min(0)).astype(int), np.ceil(px.max(0)).astype(int)
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def relocate_object(model: LayoutPerception, images: dict[str, torch.Tensor], points: dict[str, torch.Tensor],
                    targets: torch.Tensor, centres: dict[str, torch.Tensor] | None, share: float, patch: int,
                    region: tuple[int, int, int, int], rng: np.random.Generator):
    """Swap the object's patch of the calibrated camera's image with one elsewhere in `region`, clear of the goal,
    for `share` of the samples; the object's keypoint target and yaw-window centre move with it and its (x, y)
    target goes to where the new point's ray meets the object's plane. The patch swapped in is mostly table (a
    seam shows on a checkered one, at both spots): the object has moved and nothing else has."""
    from smolmem.perception.model import TARGET_NAMES, ray_plane_xy

    cfg = model.config
    cam, size, half = cfg.calibrated["camera"], cfg.image_size, patch // 2
    uv = points[cam].clone()
    pixel = (uv + 1) * size / 2 - 0.5
    x0, y0, x1, y1 = region
    x0, y0, x1, y1 = max(x0, half), max(y0, half), min(x1, size - 1 - half), min(y1, size - 1 - half)
    out = images[cam].clone()
    step = torch.zeros(len(uv), 2)
    for i in range(len(uv)):
        if rng.random() >= share or torch.isnan(pixel[i]).any() or x1 <= x0 or y1 <= y0:
            continue
        cx, cy = (int(v) for v in pixel[i, 0].round().tolist())
        if not (half <= cx < size - half and half <= cy < size - half):
            continue
        for _ in range(10):  # a spot clear of the object's own patch and of the goal
            qx, qy = int(rng.integers(x0, x1 + 1)), int(rng.integers(y0, y1 + 1))
            clear_goal = torch.isnan(pixel[i, 1]).any() or max(abs(qx - pixel[i, 1, 0]), abs(qy - pixel[i, 1, 1])) > 3 * half
            if max(abs(qx - cx), abs(qy - cy)) > 2 * half and clear_goal:
                break
        else:
            continue
        a = out[i, :, cy - half:cy + half + 1, cx - half:cx + half + 1].clone()
        out[i, :, cy - half:cy + half + 1, cx - half:cx + half + 1] = out[i, :, qy - half:qy + half + 1,
                                                                          qx - half:qx + half + 1]
        out[i, :, qy - half:qy + half + 1, qx - half:qx + half + 1] = a
        step[i] = torch.tensor([qx - cx, qy - cy], dtype=torch.float32) * 2 / size
    moved = step.abs().sum(-1) > 0
    uv[:, 0] = uv[:, 0] + step
    targets = targets.clone()
    j = TARGET_NAMES.index("object.x")
    xy = model.object_to_grasp(ray_plane_xy(uv[:, 0], cfg.calibrated, cfg.plane_z[0]), targets)
    targets[moved, j:j + 2] = ((xy - model.mean[j:j + 2]) / model.std[j:j + 2])[moved]
    centres = dict(centres or {})
    if cam in centres:
        centres[cam] = centres[cam] + step
    return {**images, cam: out}, {**points, cam: uv}, targets, centres or None


def camera_model(robot: str, camera: str) -> dict:
    """A fixed camera's pose and field of view (LayoutPerceptionConfig.calibrated), from the rig's model."""
    from smolmem.perception.kinematic import ArmKinematics

    kinematics = ArmKinematics(robot)
    kinematics.pose(np.zeros(6))
    cam = kinematics.handles.cameras.get(camera)
    if cam is None or kinematics.model.cam_bodyid[cam] != 0:
        raise SmolMemError(f"camera {camera!r} is not a fixed camera of the {robot} rig: the geometric read-out needs "
                           "one that does not move with the arm (top)")
    return {"camera": camera, "pos": kinematics.data.cam_xpos[cam].tolist(),
            "xmat": kinematics.data.cam_xmat[cam].tolist(), "fovy": float(kinematics.model.cam_fovy[cam])}


def _take(frames: LayoutFrames, index: np.ndarray) -> LayoutFrames:
    return LayoutFrames(images={c: v[index] for c, v in frames.images.items()},
                        instructions=[frames.instructions[i] for i in index], states=frames.states[index],
                        seeds=[frames.seeds[i] for i in index],
                        image_points={c: v[index] for c, v in frames.image_points.items()}
                        if frames.image_points is not None else None)

"""Evaluates a policy checkpoint on a twin task over N seeds, in parallel worker processes.

Each worker builds the env, policy and processors exactly as `lerobot-eval` does (same factories, same
order after `set_seed`) and runs LeRobot's own `rollout` one seed at a time, so with one worker the
episodes are identical to `lerobot-eval --env.type=smolmem --eval.batch_size=1 --seed=SEED`. The twin seeds
each episode from its seed and a SmolMem policy seeds its noise from the episode's first observation, so an
episode's outcome does not depend on how the seeds are split between workers (another LeRobot policy draws from
torch's generator, which a worker seeds once with its first seed).
Videos show both cameras with the policy's memory gate drawn under them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import os
import queue as queue_mod
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError
from smolmem.evaluate.stats import success_summary
from smolmem.paths import write_atomic
from smolmem.policy.checkpoint import has_memory, load_policy_config, memory_gate, perceives_layout
from smolmem.schema import LAYOUT, LIVE, OFF

logger = logging.getLogger(__name__)


@dataclass
class EvalSpec:
    """What `smolmem eval` evaluates and where it writes."""

    policy_path: str  # local pretrained_model folder or Hub id
    task: str = "SO101CueRecall-v0"
    episodes: int = 20
    start_seed: int = 100_000  # held out: datasets are recorded from seed 0 up
    workers: int = 1
    videos: int = 2  # episodes rendered to MP4 (with the memory gate drawn)
    rerun: bool = False  # also save the rendered episodes as Rerun recordings (.rrd)
    label: str | None = None  # drawn on the videos (default: the checkpoint's name)
    output_dir: Path | None = None
    device: str = "cpu"
    image_size: int | None = None  # None: the checkpoint's image size
    cameras: list[str] | None = None  # None: the checkpoint's twin cameras (top, wrist), else both
    rename_map: dict[str, str] = field(default_factory=dict)
    environment_state: str | None = None  # LAYOUT, LIVE or OFF (schema); None: what the checkpoint reads
    environment_state_noise: float = 0.0  # metres: a per-episode error of that state (how precise must perception be)
    layout_perception: str | None = None  # a perception model folder whose first-frame prediction is the layout
    policy_overrides: dict = field(default_factory=dict)  # e.g. {"inference_dtype": "bfloat16"}
    language_probe: str | None = None  # PickPlace: "other" (name the distractor) or "blank" (no instruction)

    def seeds(self) -> list[int]:
        return list(range(self.start_seed, self.start_seed + self.episodes))


def env_config(spec: EvalSpec):
    from smolmem.lerobot_plugins.env_config import SmolMemEnvConfig
    from smolmem.sim.env import CAMERAS

    return SmolMemEnvConfig(task=spec.task, image_size=spec.image_size or 128, cameras=list(spec.cameras or CAMERAS),
                            environment_state=spec.environment_state if spec.environment_state != OFF else None,
                            environment_state_noise=spec.environment_state_noise,
                            layout_perception=str(spec.layout_perception) if spec.layout_perception else None,
                            language_probe=spec.language_probe)


def resolve_inputs(spec: EvalSpec, policy_cfg) -> EvalSpec:
    """Fill image size, cameras and the privileged environment state from what the checkpoint was trained on
    (unless given)."""
    from dataclasses import replace

    from smolmem.sim.env import CAMERAS

    visual = {k: f for k, f in policy_cfg.input_features.items() if k.startswith("observation.images.")}
    trained = [k.removeprefix("observation.images.") for k in visual]
    renamed_to = {v.removeprefix("observation.images.") for v in spec.rename_map.values()}
    cams = spec.cameras or ([c for c in trained if c in CAMERAS] if set(trained) <= set(CAMERAS) and not renamed_to
                            else list(CAMERAS))
    size = spec.image_size or (int(next(iter(visual.values())).shape[-1]) if visual else 128)
    env_state = spec.environment_state
    if (env_state is None and "observation.environment_state" in policy_cfg.input_features
            and not perceives_layout(policy_cfg)):
        env_state = getattr(policy_cfg, "environment_state_kind", None) or LIVE
    return replace(spec, cameras=cams, image_size=size, environment_state=env_state)


def check_features(policy_cfg, env_cfg, rename_map: dict[str, str]) -> None:
    """Fail before any rollout if the checkpoint expects inputs the task does not provide."""
    provided = {rename_map.get(v, v) for k, v in env_cfg.features_map.items() if k != "action"}
    expected = set(policy_cfg.input_features)
    missing = sorted(expected - provided)
    optional = {f"observation.images.{c}" for c in getattr(policy_cfg, "optional_cameras", [])}
    missing = [k for k in missing if k not in optional]
    if perceives_layout(policy_cfg):
        missing = [k for k in missing if k != "observation.environment_state"]
    if "observation.environment_state" in missing:
        raise SmolMemError("the checkpoint reads the sim's privileged observation.environment_state: evaluate it "
                           "with the twin's state on (smolmem eval does so unless told otherwise; lerobot-eval: "
                           "--env.environment_state=layout or live, as it was trained)")
    if missing:
        extra = sorted(provided - expected)
        hint = (f" --rename-map '{{\"{extra[0]}\": \"{missing[0]}\"}}'" if extra else "")
        raise SmolMemError(
            f"the checkpoint expects {missing} but the task provides {sorted(provided)}: rename the task's "
            f"keys to the checkpoint's with{hint or ' --rename-map'}, or evaluate with the cameras it was "
            "trained on (--cameras)")
    action = policy_cfg.output_features.get("action")
    if action is not None and tuple(action.shape) != tuple(env_cfg.features["action"].shape):
        raise SmolMemError(f"the checkpoint predicts {tuple(action.shape)} actions, the twin takes "
                           f"{tuple(env_cfg.features['action'].shape)}")


def draw_gate_frame(top: np.ndarray, wrist: np.ndarray | None, gate: float | None, step: int, label: str,
                    memory: bool = True) -> np.ndarray:
    """Cameras side by side (upscaled x2) with a gate bar and the step drawn underneath."""
    from PIL import Image, ImageDraw

    tiles = [t for t in (top, wrist) if t is not None]
    img = np.concatenate(tiles, axis=1)
    img = np.repeat(np.repeat(img, 2, axis=0), 2, axis=1)
    h, w = img.shape[:2]
    canvas = Image.new("RGB", (w, h + 40), (20, 20, 20))
    canvas.paste(Image.fromarray(img), (0, 0))
    draw = ImageDraw.Draw(canvas)
    draw.text((6, h + 4), f"{label}  step {step}", fill=(230, 230, 230))
    if gate is not None:
        x0, x1 = 6, w - 60
        draw.rectangle([x0, h + 22, x1, h + 34], outline=(120, 120, 120))
        draw.rectangle([x0, h + 22, x0 + int((x1 - x0) * gate), h + 34], fill=(240, 150, 30))
        draw.text((x1 + 6, h + 22), f"g={gate:.2f}", fill=(240, 150, 30))
    else:
        draw.text((6, h + 22), "memory: nothing stored yet" if memory else "no memory", fill=(150, 150, 150))
    return np.asarray(canvas)


def _worker(spec: EvalSpec, seeds: list[int], video_seeds: set[int], out: Callable[[dict], None],
            threads: int) -> None:
    import torch
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.envs.utils import close_envs
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout
    from lerobot.utils.random_utils import set_seed

    from smolmem.viz.rerun_view import RolloutRecording
    from smolmem.viz.video import write_mp4

    torch.set_num_threads(threads)
    env_cfg = env_config(spec)
    policy_cfg = load_policy_config(spec.policy_path)
    for key, value in spec.policy_overrides.items():
        setattr(policy_cfg, key, value)
    policy_cfg.device = spec.device
    check_features(policy_cfg, env_cfg, spec.rename_map)
    # the order of lerobot-eval's eval_main, so that the random streams line up
    set_seed(seeds[0])
    envs = make_env(env_cfg, n_envs=1)
    env = next(iter(next(iter(envs.values())).values()))
    policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg, rename_map=spec.rename_map)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy_cfg=policy_cfg, pretrained_path=policy_cfg.pretrained_path,
        preprocessor_overrides={"device_processor": {"device": str(policy.config.device)},
                                "rename_observations_processor": {"rename_map": spec.rename_map}})
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    label = f"{spec.task}  {spec.label or checkpoint_name(spec.policy_path)}"
    with_memory = has_memory(policy)
    try:
        for seed in seeds:
            frames: list[np.ndarray] = []
            gates: list[float | None] = []
            rendered = seed in video_seeds and spec.output_dir is not None
            rrd = (RolloutRecording(Path(spec.output_dir) / "rerun" / f"episode_seed{seed}.rrd", label)
                   if rendered and spec.rerun else None)

            def on_render(vec_env, frames=frames, gates=gates, rendered=rendered, rrd=rrd) -> None:
                twin = vec_env.envs[0].unwrapped
                gate = memory_gate(policy)
                gates.append(gate)
                if rendered:
                    cams = {c: twin.render_camera(c) for c in twin.camera_names[:2]}
                    tiles = list(cams.values())
                    frames.append(draw_gate_frame(tiles[0], tiles[1] if len(tiles) > 1 else None, gate,
                                                  twin.step_count, label, memory=with_memory))
                    if rrd is not None:
                        rrd.log(twin.step_count, cams, twin.joint_positions(), gate)

            start = time.perf_counter()
            with torch.no_grad(), open(os.devnull, "w") as quiet, contextlib.redirect_stderr(quiet):
                # rollout's per-step progress bar would break ours
                data = rollout(env, policy, env_pre, env_post, preprocessor, postprocessor, seeds=[seed],
                               render_callback=on_render)
            done = data["done"][0]
            length = int(done.float().argmax()) + 1 if bool(done.any()) else int(done.numel())
            success = bool(data["success"][0, :length].any())
            video = None
            if frames:
                video = str(write_mp4(frames, Path(spec.output_dir) / "videos" / f"episode_seed{seed}.mp4",
                                      fps=env_cfg.fps))
            if rrd is not None:
                rrd.close()
            valid = [g for g in gates if g is not None]
            twin = env.envs[0].unwrapped
            out({"seed": seed, "success": success, "outcome": getattr(twin, "last_outcome", None),
                 "sum_reward": float(data["reward"][0, :length].sum()),
                 "steps": length, "seconds": time.perf_counter() - start, "video": video,
                 "last_action": [round(float(a), 6) for a in data["action"][0, length - 1]],
                 "mean_gate": float(np.mean(valid)) if valid else None})
    finally:
        close_envs(envs)


def failure_counts(results: list[dict]) -> dict[str, int]:
    """How the failed episodes ended (`Task.outcome`: "slipped from the jaws", ...), the most frequent first."""
    counts = Counter(r["outcome"] for r in results if not r["success"] and r.get("outcome"))
    return dict(counts.most_common())


def checkpoint_name(path: str) -> str:
    """A run's name from its checkpoint path (`<run>/checkpoints/<step>/pretrained_model` -> `<run>`)."""
    parts = Path(str(path)).parts
    if len(parts) >= 4 and parts[-1] == "pretrained_model" and parts[-3] == "checkpoints":
        return parts[-4]  # <run>/checkpoints/<step>/pretrained_model
    return parts[-1] if parts else str(path)


def _process_main(spec: EvalSpec, seeds: list[int], video_seeds: set[int], q, threads: int) -> None:
    import threading

    from tqdm import tqdm

    from smolmem.console import quiet_like_parent

    quiet_like_parent()
    tqdm.set_lock(threading.RLock())  # tqdm's default multiprocessing lock would leak semaphores at exit
    try:
        _worker(spec, seeds, video_seeds, q.put, threads)
    except SmolMemError as err:
        q.put({"error": str(err)})
    except BaseException as err:  # report, then let the parent stop the others
        q.put({"error": f"{type(err).__name__}: {err}"})
    q.put({"worker_done": True})


def evaluate(spec: EvalSpec, progress: Callable[[dict], None] | None = None) -> dict:
    """Run all episodes; returns (and writes to OUTPUT_DIR/eval_info.json) per-episode results and a summary."""
    if spec.episodes < 1:
        raise SmolMemError("--episodes must be at least 1")
    policy_cfg = load_policy_config(spec.policy_path)  # fail fast, before any process starts
    steps, chunk = spec.policy_overrides.get("n_action_steps"), getattr(policy_cfg, "chunk_size", None)
    if steps is not None and chunk is not None and not 1 <= steps <= chunk:
        raise SmolMemError(f"n_action_steps {steps} is outside 1..{chunk}: the checkpoint predicts chunks of {chunk}")
    spec = resolve_inputs(spec, policy_cfg)
    if spec.environment_state_noise and not spec.environment_state:
        raise SmolMemError("a state noise applies to a checkpoint that reads the sim's observation.environment_state "
                           "(--policy.use_environment_state=true); this one does not")
    if spec.layout_perception and spec.environment_state != LAYOUT:
        raise SmolMemError("--perception predicts the first frame's layout, for a checkpoint trained on "
                           "`--environment-state layout` data; this one reads "
                           f"{spec.environment_state or 'no environment state'}")
    if spec.layout_perception:
        from smolmem.perception import LayoutPerception

        LayoutPerception.load(spec.layout_perception)  # a clear error before any worker starts
    check_features(policy_cfg, env_config(spec), spec.rename_map)
    seeds = spec.seeds()
    workers = max(1, min(spec.workers, len(seeds)))
    video_seeds = set(seeds[: spec.videos])
    blocks = [[int(s) for s in b] for b in np.array_split(np.array(seeds), workers) if len(b)]
    threads = max(1, (os.cpu_count() or 1) // workers)
    results: list[dict] = []
    start = time.perf_counter()

    def take(item: dict) -> None:
        if "error" in item:
            raise SmolMemError(f"evaluation failed: {item['error']}")
        results.append(item)
        if progress:
            progress(item)

    if workers == 1:
        _worker(spec, blocks[0], video_seeds, take, threads)
    else:
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        procs = [ctx.Process(target=_process_main, args=(spec, b, video_seeds, q, threads),
                             daemon=True) for b in blocks]
        for p in procs:
            p.start()
        try:
            finished = 0
            while finished < len(procs):
                try:
                    item = q.get(timeout=5)
                except queue_mod.Empty:
                    if not any(p.is_alive() for p in procs):
                        raise SmolMemError("an evaluation worker died without a result (out of memory?)") from None
                    continue
                if item.get("worker_done"):
                    finished += 1
                else:
                    take(item)
        finally:
            for p in procs:
                if p.is_alive():
                    p.terminate()
                p.join(timeout=10)
            q.close()
            q.join_thread()
    results.sort(key=lambda r: r["seed"])
    info = {"task": spec.task, "policy": str(spec.policy_path), "seeds": [spec.start_seed, spec.start_seed + spec.episodes],
            "workers": workers, "eval_s": time.perf_counter() - start, "per_episode": results,
            "summary": success_summary([r["success"] for r in results]),
            "spec": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(spec).items()}}
    gates = [r["mean_gate"] for r in results if r.get("mean_gate") is not None]
    info["summary"]["mean_gate"] = float(np.mean(gates)) if gates else None
    info["summary"]["failures"] = failure_counts(results)
    if spec.output_dir is not None:
        out = Path(spec.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "eval_info.json", json.dumps(info, indent=2))
    return info

"""Task instructions written by a vision-language model from an episode's key frames (`smolmem curate caption`).

Episodes whose task is missing, a placeholder or a paragraph get a few evenly spaced frames of one camera
shown to an image-text-to-text model (default SmolVLM2 by Hub id; any `transformers` model of that kind by
id or local folder), in process on the CPU, in batches. The answer is normalised to one short imperative
sentence and written with LeRobot's `modify_tasks`. Answers are cached per episode (dataset, episode span,
model, prompt, frames) under smolmem's cache, so a rerun, or the real run after a `--dry-run`, asks nothing
again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from smolmem.curate.inspection import episode_tasks, task_problem
from smolmem.errors import SmolMemError
from smolmem.paths import cache_dir, write_atomic

logger = logging.getLogger(__name__)

DEFAULT_MODEL = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"
PROMPT = ("These frames show a robot arm doing one task, first to last. Write the instruction the robot was "
          "given, as one short imperative sentence, for example: Pick up the red cube and put it in the bowl.")
MAX_WORDS = 16
_PREFIXES = re.compile(r"^(assistant|answer|instruction|task|the instruction is|the task is)\s*[:\-]\s*", re.I)


class Captioner(Protocol):
    """Anything that turns groups of frames into text: one string per group."""

    name: str

    def describe(self, frames: list[list], prompt: str) -> list[str]: ...


class TransformersCaptioner:
    """An image-text-to-text model through `transformers`' AutoProcessor / AutoModelForImageTextToText."""

    def __init__(self, model: str = DEFAULT_MODEL, device: str = "cpu", max_new_tokens: int = 24,
                 image_size: int | None = None):
        import torch
        from transformers import AutoModelForImageTextToText, AutoProcessor

        self.name = str(model)
        self.max_new_tokens = max_new_tokens
        try:
            self.processor = AutoProcessor.from_pretrained(model)
            self.model = AutoModelForImageTextToText.from_pretrained(model, dtype=torch.float32).to(device).eval()
        except (OSError, ValueError) as err:
            raise SmolMemError(f"cannot load the captioning model {model!r} ({str(err).splitlines()[0]}): give a Hub "
                               "id you can download, or a local folder saved with save_pretrained (--model DIR)") from err
        ip = getattr(self.processor, "image_processor", None)
        if ip is not None and hasattr(ip, "do_image_splitting"):
            ip.do_image_splitting = False  # one tile a frame: the frames, not their detail, tell the task
        if image_size and ip is not None and hasattr(ip, "max_image_size"):
            ip.max_image_size = {"longest_edge": image_size}
            ip.size = {"longest_edge": image_size}
        tok = self.processor.tokenizer
        if tok.padding_side != "left":
            tok.padding_side = "left"  # generation continues every prompt from its last token
        self.device = device

    def describe(self, frames: list[list], prompt: str) -> list[str]:
        import torch

        message = [{"role": "user", "content": [*({"type": "image"} for _ in frames[0]), {"type": "text", "text": prompt}]}]
        text = self.processor.apply_chat_template(message, add_generation_prompt=True)
        # one prompt, the same number of frames per episode: every sequence has the same length, nothing to pad
        inputs = self.processor(text=[text] * len(frames), images=frames, return_tensors="pt")
        inputs = {k: v.to(self.device) for k, v in inputs.items()}
        with torch.inference_mode():
            # some published configs say use_cache=false (a training setting): decoding without the cache
            # recomputes the whole prompt, images included, for every new token
            out = self.model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False, use_cache=True)
        return self.processor.batch_decode(out[:, inputs["input_ids"].shape[1]:], skip_special_tokens=True)


def normalise_instruction(text: str) -> str | None:
    """One short imperative sentence from a model's answer, or None when nothing usable is left."""
    t = (text or "").strip().splitlines()[0] if (text or "").strip() else ""
    t = _PREFIXES.sub("", t).strip().strip("\"'`*-• ").strip()
    t = re.split(r"(?<=[.!?])\s", t)[0]
    t = re.sub(r"\s+", " ", t).rstrip(".!?;:, ")
    words = t.split()
    if not words:
        return None
    t = " ".join(words[:MAX_WORDS])
    t = t[0].upper() + t[1:]
    if task_problem(t):
        return None
    return t + "."


@dataclass
class CaptionChange:
    episode: int
    old: str
    new: str | None  # None: the model gave nothing usable; the episode keeps its task
    cached: bool


def needs_caption(task: str) -> bool:
    return task_problem(task) is not None


def key_frame_indices(start: int, end: int, n: int) -> list[int]:
    """`n` evenly spaced frame indices of the episode [start, end), inner frames first to last."""
    length = end - start
    if length <= 0:
        return []
    return sorted({start + int(round((i + 0.5) / n * (length - 1))) for i in range(n)})


def _cache_file(root: Path, model: str) -> Path:
    digest = hashlib.sha1(f"{Path(root).resolve()}|{model}".encode()).hexdigest()[:16]
    return cache_dir() / "captions" / f"{digest}.json"


def _to_pil(t):
    from PIL import Image

    a = t.detach().cpu().numpy()
    if a.ndim == 3 and a.shape[0] in (1, 3):
        a = np.moveaxis(a, 0, -1)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255).round().astype(np.uint8)
    return Image.fromarray(a.squeeze() if a.shape[-1] == 1 else a)


def caption_episodes(dataset, captioner: Captioner, camera: str | None = None, frames: int = 3, batch_size: int = 4,
                     only_needed: bool = True, prompt: str = PROMPT,
                     progress: Callable[[int, int], None] | None = None) -> list[CaptionChange]:
    """Ask `captioner` for the episodes' instructions (those that need one unless `only_needed` is False)."""
    meta = dataset.meta
    cams = meta.camera_keys
    if not cams:
        raise SmolMemError("the dataset has no cameras to caption from")
    key = camera if camera in cams else f"observation.images.{camera}" if camera else cams[0]
    if key not in cams:
        raise SmolMemError(f"no camera {camera!r} in the dataset: it has {', '.join(c.split('.')[-1] for c in cams)}")
    tasks = episode_tasks(meta)
    spans = {int(r["episode_index"]): (int(r["dataset_from_index"]), int(r["dataset_to_index"]))
             for r in meta.episodes.select_columns(["episode_index", "dataset_from_index", "dataset_to_index"])}
    todo = [ep for ep in sorted(tasks) if not only_needed or needs_caption(tasks[ep])]
    cache_path = _cache_file(meta.root, captioner.name)
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}

    def cache_key(ep: int) -> str:
        return hashlib.sha1(f"{spans[ep]}|{key}|{frames}|{prompt}".encode()).hexdigest()[:16]

    changes: dict[int, CaptionChange] = {}
    missing = [ep for ep in todo if cache_key(ep) not in cache]
    for ep in todo:
        if ep not in missing:
            changes[ep] = CaptionChange(ep, tasks[ep], normalise_instruction(cache[cache_key(ep)]), True)
    for i in range(0, len(missing), batch_size):
        batch = missing[i:i + batch_size]
        images = [[_to_pil(dataset[j][key]) for j in key_frame_indices(*spans[ep], frames)] for ep in batch]
        answers = captioner.describe(images, prompt)
        for ep, answer in zip(batch, answers, strict=True):
            cache[cache_key(ep)] = answer
            changes[ep] = CaptionChange(ep, tasks[ep], normalise_instruction(answer), False)
        write_atomic(cache_path, json.dumps(cache, indent=1))
        if progress:
            progress(min(i + batch_size, len(missing)), len(missing))
    return [changes[ep] for ep in todo]


def write_captions(dataset, changes: list[CaptionChange]) -> int:
    """Write the usable captions with LeRobot's modify_tasks (the dataset is modified: pass a working copy)."""
    from lerobot.datasets.dataset_tools import modify_tasks

    new = {c.episode: c.new for c in changes if c.new}
    if new:
        modify_tasks(dataset, episode_tasks=new)
    return len(new)

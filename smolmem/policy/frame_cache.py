"""CPU training caches: what the frozen parts compute for each dataset frame, kept in RAM (bf16) across steps.

Two granularities share one mechanism: the vision tower's features (valid whenever the images are not
augmented) and, with a frozen connector, the whole prefix encoding (every kept LM layer's K/V, the
visual features, the cognitive token, and the frozen world model's imagined tokens), which removes the
language model and the world model from the training step. Whole prefix caches can be saved to and read
from one safetensors file, so that runs with the same frozen parts share them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from smolmem.paths import atomic_file
from smolmem.policy.backbone import PrefixEncoding


def frame_keys(index: Tensor | None, frame_index: Tensor | None, offsets: list[int], b: int, every: int = 1
               ) -> list[int] | None:
    """Dataset index of every (sample, group frame) at position sample * G + frame; None without indices.
    With `every` > 1, each frame maps to the last one before it whose episode frame index is a multiple of
    `every` (the frames whose prefixes are cached)."""
    if index is None or frame_index is None:
        return None
    off = torch.tensor(offsets, device=index.device)
    now, frame = index.reshape(b, 1).long(), frame_index.reshape(b, 1).long()
    # LeRobot clamps frames before the episode start to its first frame
    keys = torch.where(frame + off >= 0, now + off, now - frame)
    if every > 1:
        keys = keys - (frame + off).clamp(min=0) % every
    return keys.flatten().tolist()


class FrameCache:
    """Dataset frame index -> stored item, bounded by `max_frames` (later frames are computed, not kept)."""

    def __init__(self, max_frames: int):
        self.max_frames = max_frames
        self.items: dict[int, object] = {}

    def __len__(self) -> int:
        return len(self.items)

    def lookup(self, keys: list[int], compute: Callable[[list[int]], list], store: Callable = lambda x: x) -> list:
        """Items for `keys` (positions in the batch); `compute(positions)` makes the missing ones, `store`
        turns a fresh item into its cached form. Fresh items are returned as computed."""
        todo = [i for i, k in enumerate(keys) if k not in self.items]
        fresh = dict(zip(todo, compute(todo), strict=True)) if todo else {}
        for i in todo:
            if len(self.items) < self.max_frames:
                self.items[keys[i]] = store(fresh[i])
        return [fresh[i] if i in fresh else self.items[k] for i, k in enumerate(keys)]


def pack_prefix(enc: PrefixEncoding) -> list[tuple]:
    """One bf16 item per frame of an encoding, its right padding dropped."""
    items = []
    for j in range(enc.prefix_mask.shape[0]):
        n = int(enc.prefix_mask[j].nonzero().max()) + 1
        items.append(([(k[j, :, :n].to(torch.bfloat16), v[j, :, :n].to(torch.bfloat16)) for k, v in enc.layer_kv],
                      enc.prefix_mask[j, :n], enc.visual_features[j].to(torch.bfloat16), enc.camera_mask[j],
                      enc.cognitive[j], None if enc.imagined is None else enc.imagined[j].to(torch.bfloat16),
                      None if enc.fine_features is None else enc.fine_features[j].to(torch.bfloat16)))
    return items


def unpack_prefix(items: list[tuple], dtype: torch.dtype) -> PrefixEncoding:
    """Stack per-frame items back into a batch, padding prefixes of different lengths (masked out)."""
    length = max(it[1].shape[0] for it in items)

    def pad(t: Tensor) -> Tensor:  # (kv_heads, n, d) -> (kv_heads, length, d)
        return F.pad(t, (0, 0, 0, length - t.shape[1]))

    layer_kv = [(torch.stack([pad(it[0][layer][0]) for it in items]).to(dtype),
                 torch.stack([pad(it[0][layer][1]) for it in items]).to(dtype)) for layer in range(len(items[0][0]))]
    mask = torch.stack([F.pad(it[1], (0, length - it[1].shape[0])) for it in items])
    imagined = None if items[0][5] is None else torch.stack([it[5] for it in items]).float()
    fine = None if items[0][6] is None else torch.stack([it[6] for it in items]).float()
    return PrefixEncoding(layer_kv, mask, torch.stack([it[2] for it in items]).float(),
                          torch.stack([it[3] for it in items]), torch.stack([it[4] for it in items]).float(), imagined,
                          fine)


PREFIX_FILE_FORMAT = "1"


def save_prefix_items(items: dict[int, tuple], path: Path, metadata: dict[str, str]) -> None:
    """Write packed prefix items (dataset index -> `pack_prefix` item) to one safetensors file, atomically."""
    keys = sorted(items)
    its = [items[k] for k in keys]
    layers = len(its[0][0])
    tensors = {"index": torch.tensor(keys, dtype=torch.int64),
               "lengths": torch.tensor([it[1].shape[0] for it in its], dtype=torch.int64),
               "prefix_mask": torch.cat([it[1] for it in its]),
               "visual_features": torch.stack([it[2] for it in its]), "camera_mask": torch.stack([it[3] for it in its]),
               "cognitive": torch.stack([it[4] for it in its])}
    for layer in range(layers):  # (kv_heads, n, d) per frame, concatenated along the positions
        tensors[f"layer{layer}.k"] = torch.cat([it[0][layer][0] for it in its], dim=1)
        tensors[f"layer{layer}.v"] = torch.cat([it[0][layer][1] for it in its], dim=1)
    if its[0][5] is not None:
        tensors["imagined"] = torch.stack([it[5] for it in its])
    if its[0][6] is not None:
        tensors["fine_features"] = torch.stack([it[6] for it in its])
    with atomic_file(path) as tmp:
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp),
                  metadata={**metadata, "format": PREFIX_FILE_FORMAT, "layers": str(layers)})


def load_prefix_items(path: Path) -> tuple[dict[int, tuple], dict[str, str]]:
    """Read a `save_prefix_items` file back: (dataset index -> item, metadata)."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != PREFIX_FILE_FORMAT:
            raise ValueError(f"{path} is not a prefix cache of format {PREFIX_FILE_FORMAT}")
    t = load_file(str(path))
    lengths = t["lengths"].tolist()
    masks = t["prefix_mask"].split(lengths)
    kv = [(t[f"layer{i}.k"].split(lengths, dim=1), t[f"layer{i}.v"].split(lengths, dim=1))
          for i in range(int(meta["layers"]))]
    imagined, fine = t.get("imagined"), t.get("fine_features")
    items = {}
    for j, key in enumerate(t["index"].tolist()):
        items[key] = ([(k[j], v[j]) for k, v in kv], masks[j], t["visual_features"][j], t["camera_mask"][j],
                      t["cognitive"][j], None if imagined is None else imagined[j], None if fine is None else fine[j])
    return items, meta

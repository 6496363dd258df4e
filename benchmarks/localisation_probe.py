"""Can the frozen nano features say where the named cube is? A direct-supervision probe on PickPlace layouts.

    .venv/bin/python benchmarks/localisation_probe.py [--train 200] [--steps 2000] [--distractor both|yes|no]
        [--out FILE.json]

Renders the first frame of PickPlace seeds 0..N-1 (training) and of the 40 held-out seeds `smolmem eval`
uses (from 100000), encodes them with the nano backbone as the `nano-cpu` preset does (128 px, 2 LM layers,
seeded connector), and trains only a `SpatialReadout` (instruction-conditioned keypoints) and a linear map
from its keypoints to a position on the table, with that position as the label. No flow matching and no
state: if this cannot find an object on held-out layouts, a policy trained on as many demonstrations cannot
aim at it either. Rows: the named cube or the (large) bowl/target, with or without the distractor cube, on
the 8x8 stride-16 grid the policy caches or on the 16x16 stride-8 grid of the same network (what
`--policy.spatial_stride=8` gives the readout). Each row prints
the RMS error (cm) on the training and the held-out layouts next to the error of always predicting the mean.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

HELD_OUT_SEED = 100000


def nano_policy():
    from lerobot.configs.types import FeatureType, PolicyFeature

    from smolmem.policy.configuration_smolmem import SmolMemConfig
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    cfg = SmolMemConfig(backbone="nano", image_size=128, vlm_layers=2, device="cpu", push_to_hub=False,
                        use_memory=False, use_world_model=False, spatial_keypoints=8, spatial_stride=8)
    cfg.input_features = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, 128, 128))
                          for c in ("top", "wrist")}
    cfg.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (6,))
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (6,))}
    torch.manual_seed(0)
    return SmolMemPolicy(cfg).eval()


def encode_layouts(policy, pre, seeds: list[int], distractor: bool) -> dict:
    """Frame 0 of each seed: packed prefixes (with the stride-8 grid), the cube's and the target's table position (cm)."""
    from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE

    from smolmem.policy.frame_cache import pack_prefix
    from smolmem.sim.env import TwinEnv

    env = TwinEnv(task="PickPlace")
    env.task_spec.distractor = distractor
    items, labels = [], {"cube": [], "bowl": []}
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        batch = {f"observation.images.{c}": torch.from_numpy(obs["pixels"][c]).permute(2, 0, 1)[None].float() / 255
                 for c in ("top", "wrist")}
        batch["observation.state"] = torch.from_numpy(obs["agent_pos"]).float()[None]
        batch["task"] = [info["task"]]
        b = pre(batch)
        images = torch.stack([b[k] for k in policy.camera_keys], dim=1)  # (1, C, 3, H, W)
        with torch.no_grad():
            enc = policy.model.encode(images, torch.ones(1, images.shape[1], dtype=torch.bool), b[OBS_STATE],
                                      b[OBS_LANGUAGE_TOKENS], b[OBS_LANGUAGE_ATTENTION_MASK].bool())
        items += pack_prefix(enc)
        labels["cube"].append(env.episode.extras["cube_xy"] * 100)
        labels["bowl"].append(env.episode.extras["target_xy"] * 100)
    env.close()
    return {"items": items,
            "labels": {k: torch.tensor(np.stack(v), dtype=torch.float32) for k, v in labels.items()}}


def fit(policy, train: dict, held: dict, target: str, grid: int, steps: int) -> dict:
    from smolmem.policy.frame_cache import unpack_prefix
    from smolmem.policy.modeling_smolmem import select_frames
    from smolmem.policy.readout import SpatialReadout

    tr, te = unpack_prefix(train["items"], torch.float32), unpack_prefix(held["items"], torch.float32)
    y_tr, y_te = train["labels"][target], held["labels"][target]
    mu, sd = y_tr.mean(0), y_tr.std(0)
    bb = policy.model.backbone
    torch.manual_seed(0)
    fine = grid == 16
    readout = SpatialReadout(bb.fine_dim if fine else bb.feature_dim, bb.kv_heads * bb.head_dim, 128, 2, 8, side=grid,
                             fine=fine)
    head = torch.nn.Linear(2 * 8 * 2, 2)  # linear in the keypoints: it cannot memorise layouts on its own
    opt = torch.optim.AdamW([*readout.parameters(), *head.parameters()], lr=1e-3, weight_decay=1e-2)

    def predict(enc):
        return head(readout(enc)[2].flatten(1)) * sd + mu

    n = len(y_tr)
    for _ in range(steps):
        idx = torch.randint(0, n, (32,))
        loss = (((predict(select_frames(tr, idx)) - y_tr[idx]) / sd) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        rms_tr = ((predict(tr) - y_tr) ** 2).mean(0).sqrt()
        rms_te = ((predict(te) - y_te) ** 2).mean(0).sqrt()
    def cm(t: torch.Tensor) -> list[float]:
        return [round(float(v), 1) for v in t]

    return {"train_rms_cm": cm(rms_tr), "held_out_rms_cm": cm(rms_te), "mean_rms_cm": cm(y_te.std(0))}


def main() -> None:
    from lerobot.policies.factory import make_pre_post_processors  # noqa: F401  (registers the processors)

    from smolmem.policy.processor_smolmem import make_smolmem_pre_post_processors

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train", type=int, default=200, help="training layouts (seeds 0..N-1)")
    p.add_argument("--held-out", type=int, default=40)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--distractor", choices=("both", "yes", "no"), default="both")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/localisation_probe.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    start = time.perf_counter()
    policy = nano_policy()
    pre, _ = make_smolmem_pre_post_processors(policy.config, None)
    rows = []
    for distractor in {"both": (True, False), "yes": (True,), "no": (False,)}[args.distractor]:
        train = encode_layouts(policy, pre, list(range(args.train)), distractor)
        held = encode_layouts(policy, pre, list(range(HELD_OUT_SEED, HELD_OUT_SEED + args.held_out)), distractor)
        for target, grid in (("cube", 8), ("cube", 16), ("bowl", 8)):
            rows.append({"target": target, "distractor": distractor, "grid": grid,
                         **fit(policy, train, held, target, grid, args.steps)})
            r = rows[-1]
            print(f"{target:<5} distractor={str(distractor):<5} grid {grid:>2}x{grid:<2}  train {r['train_rms_cm']}  "
                  f"held-out {r['held_out_rms_cm']}  mean {r['mean_rms_cm']}  (x, y RMS cm)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"train_layouts": args.train, "held_out_layouts": args.held_out,
                                    "steps": args.steps, "seconds": round(time.perf_counter() - start),
                                    "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

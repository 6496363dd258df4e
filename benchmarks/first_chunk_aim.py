"""Does a policy aim from the image? Its first chunk of each episode against the recorded one, per joint.

    .venv/bin/python benchmarks/first_chunk_aim.py CHECKPOINT --root DATASET [--repo-id ID]
        [--groups train=0:25,held_out=25:125] [--out FILE.json]

At an episode's first frame the arm is at the rest pose in every episode, so only the image (and the
instruction) says where to go. For each group of episodes the script predicts the chunk of frame 0 (fixed
noise) and prints, per arm joint, the RMS error at the chunk's last step against the recorded action, next
to the error of always predicting the group's mean recorded action (what a policy that ignores the image
would reach at best). A ratio near 1 means the policy does not aim; the train group against the held-out
group separates fitting from generalising.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")


def parse_groups(text: str) -> dict[str, range]:
    groups = {}
    for part in text.split(","):
        name, span = part.split("=")
        lo, hi = (int(x) for x in span.split(":"))
        groups[name] = range(lo, hi)
    return groups


def main() -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.evaluate.offline import chunk_at, load_checkpoint

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--root", type=Path, required=True, help="a LeRobot dataset of the task (seeds as recorded)")
    p.add_argument("--repo-id", default="local/dataset")
    p.add_argument("--groups", default="train=0:25,held_out=25:125", help="name=first:end episode ranges")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/first_chunk_aim.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    policy, pre, post = load_checkpoint(args.checkpoint)
    ds = LeRobotDataset(args.repo_id, root=args.root)
    chunk = policy.config.chunk_size
    actions = np.asarray(ds.hf_dataset["action"], dtype=np.float32)
    g = torch.Generator().manual_seed(0)
    report = {"checkpoint": args.checkpoint, "dataset": str(args.root), "groups": {}}
    for name, episodes in parse_groups(args.groups).items():
        episodes = [e for e in episodes if e < ds.meta.total_episodes]
        predicted, recorded = [], []
        for ep in episodes:
            start = int(ds.meta.episodes["dataset_from_index"][ep])
            noise = torch.randn(1, chunk, actions.shape[1], generator=g)
            predicted.append(chunk_at(policy, pre, post, ds, start, noise)[-1, : len(JOINTS)])
            recorded.append(actions[start + chunk - 1, : len(JOINTS)])
        predicted, recorded = np.stack(predicted), np.stack(recorded)
        policy_rms = np.sqrt(((predicted - recorded) ** 2).mean(0))
        mean_rms = recorded.std(0)
        report["groups"][name] = {"episodes": len(episodes),
                                  "policy_rms_deg": dict(zip(JOINTS, np.round(policy_rms, 1).tolist(), strict=True)),
                                  "mean_rms_deg": dict(zip(JOINTS, np.round(mean_rms, 1).tolist(), strict=True))}
        print(f"{name} ({len(episodes)} episodes), RMS error at step {chunk} of the first chunk, degrees:")
        print(f"  {'joint':<14}{'policy':>8}{'mean':>8}{'ratio':>8}")
        for j, joint in enumerate(JOINTS):
            print(f"  {joint:<14}{policy_rms[j]:>8.1f}{mean_rms[j]:>8.1f}{policy_rms[j] / max(mean_rms[j], 1e-6):>8.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""CueRecall choice under teacher forcing: does a checkpoint head for the cued spot when it sees the expert's frames?

    .venv/bin/python benchmarks/cue_choice_replay.py CKPT [CKPT ...] [--episodes 12] [--seed 200000]

Closed-loop success mixes two skills: choosing the cued spot and touching it precisely. This separates the
first. It records `--episodes` held-out CueRecall expert episodes (seeds from `--seed`, never in a demo
dataset) and feeds each episode's own frames to the policy through `select_action` (memory writes as at
inference) up to the last chunk boundary before the arm is released, while the arm is still held, so the
frames carry no hint of the target except the cue, long gone. The chunk predicted there reaches into the
motion; its last action is compared with the expert's action at that step for each of the K possible cues
(same seed, `options={"cue_index": i}`): the nearest is the policy's choice. Chance is 1/K.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from smolmem.evaluate.stats import wilson_interval  # noqa: E402
from smolmem.sim import env_id  # noqa: E402
from smolmem.sim.experts import make_expert  # noqa: E402
from smolmem.sim.record import RecordConfig, record_dataset  # noqa: E402


def expert_actions_per_cue(env: gym.Env, seed: int, step: int) -> np.ndarray:
    """(K, action_dim): the expert's action at `step` of episode `seed` for each possible cue."""
    out = []
    for cue in range(env.unwrapped.task_spec.num_spots):
        env.reset(seed=seed, options={"cue_index": cue})
        expert = make_expert(env)
        for _ in range(step):
            env.step(expert.act())
        out.append(expert.act())
    return np.stack(out)


def policy_plans(ckpt: str, dataset, release: int) -> tuple[list[np.ndarray], int]:
    """Per episode: the last action of the chunk predicted at the last chunk boundary before `release`, fed that
    episode's recorded frames; and the episode step that action is for."""
    from lerobot.policies.factory import make_pre_post_processors

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    policy = SmolMemPolicy.from_pretrained(ckpt).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=ckpt)
    starts = [dataset.meta.episodes[ep]["dataset_from_index"] for ep in range(dataset.meta.total_episodes)]
    n = policy.config.n_action_steps
    boundary = (release - 1) // n * n
    actions = []
    for ep in range(dataset.meta.total_episodes):
        policy.reset()
        torch.manual_seed(0)
        for i in range(boundary + 1):
            item = dataset[int(starts[ep]) + i]
            obs = {k: v[None] for k, v in item.items() if k.startswith("observation.")}
            obs["task"] = [item["task"]]
            with torch.no_grad():
                if i < boundary:
                    policy.select_action(pre(obs))
                else:
                    chunk = policy.predict_action_chunk(pre(obs))
        actions.append(post(chunk[:, -1])[0].numpy())
    return actions, boundary + chunk.shape[1] - 1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", help="pretrained_model folders")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--seed", type=int, default=200_000)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/cue_choice_replay.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        record_dataset(RecordConfig(repo_id="local/cue_choice", root=root, task="CueRecall", episodes=args.episodes,
                                    image_size=args.image_size, seed=args.seed))
        ds = LeRobotDataset("local/cue_choice", root=root)
        env = gym.make(env_id("so101", "CueRecall"), image_size=args.image_size, cameras=("top",))
        release = env.unwrapped.task_spec.release_step
        starts = [ds.meta.episodes[ep]["dataset_from_index"] for ep in range(args.episodes)]
        rows, refs, cues, step = [], None, None, None
        for ckpt in args.checkpoints:
            acts, at = policy_plans(ckpt, ds, release)
            if at != step:  # references for the step this checkpoint's chunk reaches
                step = at
                refs = [expert_actions_per_cue(env, args.seed + ep, step) for ep in range(args.episodes)]
                recorded = [ds[int(starts[ep]) + step]["action"].numpy() for ep in range(args.episodes)]
                # the cue each recorded episode used: the reference that reproduces its action
                cues = [int(np.argmin(np.abs(r - a).sum(1))) for r, a in zip(refs, recorded, strict=True)]
                worst = max(float(np.abs(r[c] - a).max()) for r, a, c in zip(refs, recorded, cues, strict=True))
                if worst > 1e-3:
                    raise SystemExit(f"the replayed expert does not reproduce the recording (max diff {worst:.3g})")
            choices = [int(np.argmin(np.abs(r - a).sum(1))) for r, a in zip(refs, acts, strict=True)]
            correct = sum(c == t for c, t in zip(choices, cues, strict=True))
            lo, hi = wilson_interval(correct, len(cues))
            rows.append({"checkpoint": ckpt, "step": step, "episodes": len(cues), "correct": correct,
                         "pc_correct": 100 * correct / len(cues), "ci95": [100 * lo, 100 * hi],
                         "choices": choices, "cues": cues})
    k = refs[0].shape[0]
    print(f"\nCueRecall choice under teacher forcing, planned before the release (step {release}); "
          f"chance {100 / k:.0f}%")
    print(f"{'checkpoint':<70} {'correct':>9} {'%':>6} {'95% CI':>12}")
    for r in rows:
        print(f"{r['checkpoint'][-70:]:<70} {r['correct']:>4}/{r['episodes']:<4} {r['pc_correct']:>6.1f} "
              f"{r['ci95'][0]:>5.0f}-{r['ci95'][1]:<5.0f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    summary = {"release_step": release, "seed": args.seed, "chance": 1 / k, "rows": rows}
    args.out.write_text(json.dumps(summary, indent=2))
    print(f"JSON: {args.out}")


if __name__ == "__main__":
    main()

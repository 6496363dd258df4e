"""Where a policy's gripper goes on PickPlace, against the named cube and the distractor (a failure diagnosis).

    .venv/bin/python benchmarks/pick_place_trace.py CHECKPOINT [--episodes 10] [--out FILE.json]

Runs held-out seeds from 100000 exactly as `smolmem eval` does (one worker) and prints, per episode, how
close the TCP came to the named cube and to the distractor (in the table plane), its height there, how low
it went and how far from the cube (in the plane) it was then, how far the gripper closed and how high the
cube was lifted. A low TCP far from the cube is an aim error; a high TCP above it, a descent error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout
    from lerobot.utils.random_utils import set_seed

    from smolmem.evaluate.rollouts import EvalSpec, env_config, load_policy_config, resolve_inputs

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/pick_place_trace.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    policy_cfg = load_policy_config(args.checkpoint)
    policy_cfg.device = "cpu"
    spec = resolve_inputs(EvalSpec(policy_path=args.checkpoint, task="SO101PickPlace-v0"), policy_cfg)
    env_cfg = env_config(spec)
    set_seed(spec.start_seed)
    envs = make_env(env_cfg, n_envs=1)
    env = next(iter(next(iter(envs.values())).values()))
    policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
    policy.eval()
    pre, post = make_pre_post_processors(policy_cfg=policy_cfg, pretrained_path=policy_cfg.pretrained_path,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    rows = []
    for seed in spec.seeds()[: args.episodes]:
        trace = []

        def on_render(vec_env, trace=trace) -> None:
            twin = vec_env.envs[0].unwrapped
            model, data = twin.model, twin.data
            trace.append((twin.tcp_position(), data.xpos[twin.task_spec.cube_body].copy(),
                          data.xpos[model.body("distractor").id].copy(), twin.joint_positions()[5]))

        with torch.no_grad():
            out = rollout(env, policy, env_pre, env_post, pre, post, seeds=[seed], render_callback=on_render)
        tcp = np.array([t[0] for t in trace])
        cube0, distractor0 = trace[0][1], trace[0][2]
        to_cube = np.linalg.norm(tcp[:, :2] - cube0[:2], axis=1)
        to_distractor = np.linalg.norm(tcp[:, :2] - distractor0[:2], axis=1)
        closest = int(to_cube.argmin())
        lowest = int(tcp[:, 2].argmin())
        rows.append({"seed": seed, "success": bool(out["success"].any()),
                     "closest_to_cube_m": round(float(to_cube.min()), 3),
                     "tcp_height_there_m": round(float(tcp[closest, 2]), 3),
                     "closest_to_distractor_m": round(float(to_distractor.min()), 3),
                     "lowest_tcp_m": round(float(tcp[lowest, 2]), 3),
                     "cube_miss_at_lowest_m": round(float(to_cube[lowest]), 3),
                     "gripper_min": round(float(min(t[3] for t in trace)), 1),
                     "cube_max_height_m": round(float(max(t[1][2] for t in trace)), 3)})
    env.close()
    keys = list(rows[0])
    print(" ".join(f"{k:>22s}" for k in keys))
    for r in rows:
        print(" ".join(f"{r[k]!s:>22s}" for k in keys))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""A policy's chunks on recorded frames against the recorded actions (PickPlace: is it the fit or the loop?).

    .venv/bin/python benchmarks/offline_chunks.py CHECKPOINT --root DATASET [--repo-id ID] [--episodes 3]
        [--frames 25,50] [--out FILE.json]

For each listed frame of the first episodes, the checkpoint predicts a chunk from the dataset's own
observation (fixed noise) and the script prints the lowest TCP height of the predicted and the recorded
chunk (forward kinematics of the twin), the gripper every 7 steps and the RMS error per arm joint. Small
errors here with failures in `smolmem eval` mean the policy fits the data but goes wrong in closed loop.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.evaluate.offline import chunk_at, load_checkpoint
    from smolmem.sim.env import TwinEnv
    from smolmem.sim.ik import ArmIK

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--root", type=Path, required=True, help="the LeRobot dataset folder it was trained on")
    p.add_argument("--repo-id", default="local/dataset")
    p.add_argument("--task", default="PickPlace", help="twin task whose arm gives the forward kinematics")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--frames", default="25,50")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/offline_chunks.json"))
    args = p.parse_args()
    torch.set_num_threads(2)
    policy, pre, post = load_checkpoint(args.checkpoint)
    ds = LeRobotDataset(args.repo_id, root=args.root)
    env = TwinEnv(task=args.task)
    ik = ArmIK(env.model, env.handles.tcp_site, env.handles.arm_qpos, env.handles.arm_dof)

    def tcp_heights(actions: np.ndarray) -> np.ndarray:
        return np.array([ik.tcp_pose(env.arm.from_lerobot(a)[:5])[0][2] for a in actions])

    chunk = policy.config.chunk_size
    actions = np.asarray(ds.hf_dataset["action"], dtype=np.float32)  # no video decoding for the recorded chunks
    g = torch.Generator().manual_seed(0)
    rows = []
    for ep in range(args.episodes):
        start = int(ds.meta.episodes["dataset_from_index"][ep])
        end = int(ds.meta.episodes["dataset_to_index"][ep])
        for f in (int(x) for x in args.frames.split(",")):
            if start + f + chunk > end:
                continue
            recorded = actions[start + f:start + f + chunk]
            predicted = chunk_at(policy, pre, post, ds, start + f,
                                 torch.randn(1, chunk, recorded.shape[1], generator=g))
            z_pred, z_rec = tcp_heights(predicted), tcp_heights(recorded)
            rows.append({"episode": ep, "frame": f,
                         "lowest_tcp_recorded_m": round(float(z_rec.min()), 3),
                         "lowest_tcp_predicted_m": round(float(z_pred.min()), 3),
                         "gripper_recorded": np.round(recorded[::7, -1], 0).tolist(),
                         "gripper_predicted": np.round(predicted[::7, -1], 0).tolist(),
                         "joint_rms_error_deg": [round(float(e), 1) for e in
                                                 np.sqrt(((predicted - recorded)[:, :5] ** 2).mean(0))]})
    env.close()
    for r in rows:
        print(f"episode {r['episode']} frame {r['frame']:>3}: lowest TCP recorded {r['lowest_tcp_recorded_m']:.3f} m, "
              f"predicted {r['lowest_tcp_predicted_m']:.3f} m; joint RMS error {r['joint_rms_error_deg']} deg")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "dataset": str(args.root), "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

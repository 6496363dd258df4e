"""How far off the PickPlace expert's idea of the cube can be and still grasp: what a policy that imitates it inherits.

    .venv/bin/python benchmarks/grasp_tolerance.py --episodes 40

The expert is misled as a policy would be: its grasp target is off by a random xy error (normal, per axis) and
its jaw heading by a random yaw error (uniform), drawn per episode. Each row runs with the open jaws centred on
the cube's side (`OPEN_JAW_OFFSET`, the default) and, for comparison, with the TCP centred on the cube, as the
expert did before: there the fixed jaw clears the cube's face by 0.5 mm, and a policy's few mm land it on top.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

import smolmem.sim.experts as experts
from smolmem.sim.env import TwinEnv

ERRORS = ((0.0, 0.0), (2.0, 0.0), (5.0, 0.0), (0.0, 20.0), (3.0, 25.0), (3.0, 45.0))  # (xy sd mm, yaw max deg)


class MisledPickPlaceExpert(experts.PickPlaceExpert):
    """The PickPlace expert whose approach, descent and close waypoints are shifted by `error` (dx, dy, dyaw)."""

    error = np.zeros(3)

    def plan(self) -> list[experts.Waypoint]:
        waypoints = super().plan()
        for wp in waypoints[:3]:
            wp.pos = wp.pos + np.array([*self.error[:2], 0.0])
            wp.yaw += self.error[2]
        return waypoints


def success(env: TwinEnv, episodes: int, xy_mm: float, yaw_deg: float, offset: float) -> int:
    experts.OPEN_JAW_OFFSET = offset
    rng = np.random.default_rng(0)
    wins = 0
    for seed in range(episodes):
        MisledPickPlaceExpert.error = np.array([*rng.normal(0.0, xy_mm / 1000, 2),
                                                np.radians(rng.uniform(-yaw_deg, yaw_deg))])
        env.reset(seed=seed)
        expert = MisledPickPlaceExpert(env)
        terminated = truncated = False
        info: dict = {}
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(expert.act())
        wins += bool(info["is_success"])
    return wins


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--robot", default="so101")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/grasp_tolerance.json"))
    args = p.parse_args()
    env = TwinEnv("PickPlace", robot=args.robot, image_size=64, cameras=("top",))
    default = experts.OPEN_JAW_OFFSET
    rows = []
    print(f"{'xy error sd':>12s} {'yaw error':>10s} {'jaws centred on the cube side':>30s} {'TCP on the cube':>16s}")
    for xy_mm, yaw_deg in ERRORS:
        now = success(env, args.episodes, xy_mm, yaw_deg, default)
        before = success(env, args.episodes, xy_mm, yaw_deg, 0.0)
        rows.append({"xy_error_sd_mm": xy_mm, "yaw_error_max_deg": yaw_deg, "episodes": args.episodes,
                     "open_jaw_offset_m": default, "successes": now, "successes_tcp_on_cube": before})
        print(f"{xy_mm:9.0f} mm {yaw_deg:6.0f} deg {now:>24d}/{args.episodes} {before:>13d}/{args.episodes}",
              flush=True)
    experts.OPEN_JAW_OFFSET = default
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": platform.platform(), "robot": args.robot, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

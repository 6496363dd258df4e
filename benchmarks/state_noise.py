"""How precise must perception be? A checkpoint told the layout, evaluated with the layout off by N cm.

    .venv/bin/python benchmarks/state_noise.py CHECKPOINT [--task PickPlace] [--episodes 30]
        [--noise-cm 0,1,2] [--workers 2] [--out FILE.json]

CHECKPOINT reads the sim's privileged observation.environment_state (`recipes/state_upper_bound.sh`,
`--policy.use_environment_state=true`). Each noise level offsets the object's and the goal's (x, y) by a
Gaussian draw per episode, constant within it, as a perception error would; the layouts and seeds are the same
at every level (held out, from 100000). The success rate against the noise is the precision a vision path has to
reach before its policy can succeed as often as the one that is told. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    from smolmem.cli.eval import task_id
    from smolmem.evaluate.rollouts import EvalSpec, evaluate

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--task", default="PickPlace")
    p.add_argument("--robot", default="so101")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=100_000)
    p.add_argument("--noise-cm", default="0,1,2", help="comma-separated standard deviations in cm")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/state_noise.json"))
    args = p.parse_args()
    rows = []
    for cm in (float(x) for x in args.noise_cm.split(",")):
        start = time.perf_counter()
        info = evaluate(EvalSpec(policy_path=args.checkpoint, task=task_id(args.task, args.robot),
                                 episodes=args.episodes, start_seed=args.seed, workers=args.workers, videos=0,
                                 environment_state_noise=cm / 100))
        s = info["summary"]
        rows.append({"noise_cm": cm, "successes": s["successes"], "n": s["n"], "pc_success": s["pc_success"],
                     "ci95": s["ci95"], "seconds": round(time.perf_counter() - start)})
    print(f"{'noise (cm)':>10}  {'success':>9}  {'95% CI':>13}")
    for r in rows:
        print(f"{r['noise_cm']:>10.1f}  {r['successes']:>3}/{r['n']:<3}  {r['ci95'][0]:>5.1f}-{r['ci95'][1]:<5.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "task": args.task, "seeds": [args.seed,
                                    args.seed + args.episodes], "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

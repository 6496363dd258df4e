"""Does a refactor change what training writes? The same recording and training, run by two revisions, compared
file by file (sha256 of the dataset's tables, the world model's and the policy's weights, their configs).

    .venv/bin/python benchmarks/same_checkpoints.py --against REV [--steps 3] [--out benchmarks/results/same_checkpoints.json]

Each revision runs from a `git worktree` of its own with this venv (PYTHONPATH puts its `smolmem` first), so the
two differ only in smolmem's code: `smolmem sim record` (CueRecall, 2 episodes, seed 0) then `smolmem train
--preset nano-cpu` with a world-model stage, both a few steps on one thread. Weights identical bit for bit mean
the refactor kept the behaviour where the training is the same; a config that differs is listed with its keys.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from smolmem.numerics import machine_record
from smolmem.paths import write_atomic

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def sha256(path: Path, work: Path) -> str:
    """A config's hash with the run's own folder written as <work> (each revision trains in a folder of its own)."""
    data = path.read_bytes()
    if path.suffix == ".json":
        data = data.replace(str(work).encode(), b"<work>")
    return hashlib.sha256(data).hexdigest()


def run(cmd: list[str], code: Path, cwd: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd[:3])} failed under {code}:\n{proc.stderr[-3000:]}")


def train_once(code: Path, work: Path, steps: int) -> dict[str, str]:
    """Record and train with the smolmem at `code`; the sha256 of every file the comparison looks at."""
    data, runs = work / "dataset", work / "runs"
    run([str(BIN / "smolmem"), "sim", "record", "--task", "CueRecall", "--episodes", "2", "--repo-id", "local/same",
         "--root", str(data), "--seed", "0"], code, work)
    run([str(BIN / "smolmem"), "train", "--repo-id", "local/same", "--root", str(data), "--output-dir", str(runs),
         "--preset", "nano-cpu", "--world-model-steps", str(steps), "--steps", str(steps), "--",
         "--batch_size=2", "--num_workers=0", "--seed=1", f"--save_freq={steps}"], code, work)
    files = sorted(data.glob("data/**/*.parquet")) + sorted(data.glob("meta/**/*.parquet")) + [data / "meta/info.json"]
    for stage in ("world_model", "policy"):
        model = runs / stage / "checkpoints" / "last" / "pretrained_model"
        files += [model / "model.safetensors", model / "config.json"]
    return {str(f.relative_to(work)): sha256(f, work) for f in files}


def config_differences(path: str, works: dict[str, Path]) -> list[str]:
    left, right = (json.loads((w / path).read_text().replace(str(w), "<work>")) for w in works.values())
    return sorted(k for k in set(left) | set(right) if left.get(k) != right.get(k))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the revision to compare with (e.g. the commit before a refactor)")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "same_checkpoints.json")
    args = parser.parse_args()
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    base = subprocess.run(["git", "rev-parse", args.against], cwd=REPO, capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        hashes, works = {}, {}
        for name, rev in (("against", base), ("head", head)):
            code = tmp / f"code_{name}"
            subprocess.run(["git", "worktree", "add", "-q", "--detach", str(code), rev], cwd=REPO, check=True)
            try:
                works[name] = tmp / f"work_{name}"
                works[name].mkdir()
                hashes[name] = train_once(code, works[name], args.steps)
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(code)], cwd=REPO, check=False)
        rows = []
        for path in sorted(set(hashes["against"]) | set(hashes["head"])):
            same = hashes["against"].get(path) == hashes["head"].get(path)
            row = {"file": path, "same": same}
            if not same and path.endswith(".json") and path in hashes["against"] and path in hashes["head"]:
                row["keys_that_differ"] = config_differences(path, works)
            rows.append(row)
    print(f"{'file':<62} same")
    for row in rows:
        print(f"{row['file']:<62} {'yes' if row['same'] else 'NO ' + ', '.join(row.get('keys_that_differ', []))}")
    record = {"against": base, "head": head, "steps": args.steps, "machine": machine_record(),
              "how": f"benchmarks/same_checkpoints.py --against {args.against} --steps {args.steps}", "files": rows}
    write_atomic(args.out, json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

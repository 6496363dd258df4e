"""Runs `lerobot-train` as a subprocess: logs to a file, reports progress and the loss curve, resumes runs."""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.training.policy_args import check_policy_args
from smolmem.training.progress import LINES_ENV, read_progress

logger = logging.getLogger(__name__)

_STEP = re.compile(r"\bstep:(\d+(?:\.\d+)?)([KMB]?)\s.*?\bloss:([-+0-9.eE]+)")
_SCALE = {"": 1, "K": 1_000, "M": 1_000_000, "B": 1_000_000_000}


def parse_loss_line(line: str) -> tuple[int, float] | None:
    """(step, loss) from one of lerobot-train's metric lines ("step:1K smpl:8K ... loss:0.123 ..."), else None."""
    m = _STEP.search(line)
    if not m:
        return None
    return int(round(float(m.group(1)) * _SCALE[m.group(2)])), float(m.group(3))


def read_loss_curve(log: Path, records: list[dict] | None = None) -> list[tuple[int, float]]:
    """(step, loss) of a run: the child's progress lines (`progress.py`, or `records` already read from them); a
    log without any (plain lerobot-train, or a run started by an older smolmem) is read from LeRobot's metric lines."""
    records = read_progress(log) if records is None else records
    points = {int(r["step"]): float(r["loss"]) for r in records if "loss" in r}
    if not points and Path(log).is_file():
        for line in Path(log).read_text(errors="replace").splitlines():
            parsed = parse_loss_line(line)
            if parsed:
                points[parsed[0]] = parsed[1]
    return sorted(points.items())


def last_checkpoint(output_dir: Path) -> Path | None:
    """The `checkpoints/last` folder of a lerobot-train run, if it finished writing one."""
    last = Path(output_dir) / "checkpoints" / "last"
    ok = (last / "pretrained_model" / "model.safetensors").is_file() and (last / "training_state").is_dir()
    return last if ok else None


def run_lerobot_train(args: list[str], output_dir: Path, log: Path | None = None,
                      progress: Callable[[int, float], None] | None = None,
                      say: Callable[[str], None] = logger.info, env: dict[str, str] | None = None,
                      note: Callable[[str], None] | None = None) -> Path:
    """Train (or resume an interrupted run in `output_dir`); returns the final pretrained_model folder.

    `progress(step, loss)` gets the loss curve as it is logged, `note(text)` the frame-encoding progress
    before the first step; `env` is added to the child's environment.

    A run that stopped before its first checkpoint is started again from scratch; one with a checkpoint
    continues from it with LeRobot's `--resume=true`.
    """
    check_policy_args(args)  # a misspelt --policy.* fails here, not in the child minutes later
    output_dir = Path(output_dir)
    checkpoint = last_checkpoint(output_dir)
    if checkpoint is not None:
        cmd_args = [f"--config_path={checkpoint / 'pretrained_model' / 'train_config.json'}", "--resume=true"]
    else:
        shutil.rmtree(output_dir, ignore_errors=True)
        cmd_args = [*args, f"--output_dir={output_dir}"]
    # lerobot-train itself, with SmolMem's frozen prefixes encoded up front where the run caches them
    cmd = [sys.executable, "-m", "smolmem.training.prefill", *cmd_args]
    child_env = {**os.environ, **(env or {})}
    if log is None:
        say("$ lerobot-train " + " ".join(cmd_args))
        if subprocess.run(cmd, env=child_env).returncode != 0:
            raise SmolMemError("lerobot-train failed (see its output above)")
    else:
        log = Path(log)
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as fh:
            fh.write("$ lerobot-train " + " ".join(cmd_args) + "\n")
            fh.flush()
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env={**child_env, LINES_ENV: "1"})
            seen = 0
            try:
                while proc.poll() is None:
                    time.sleep(2)
                    seen = _report(log, seen, progress, note)
            except BaseException:
                proc.terminate()  # Ctrl-C: stop the child too; its last checkpoint is kept for a resume
                proc.wait(timeout=30)
                raise
            _report(log, seen, progress)
        if proc.returncode != 0:
            tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-15:])
            raise SmolMemError(f"lerobot-train failed (exit {proc.returncode}); the end of {log}:\n{tail}")
    final = last_checkpoint(output_dir)
    if final is None:
        raise SmolMemError(f"lerobot-train finished without a checkpoint in {output_dir}/checkpoints/last")
    return final / "pretrained_model"


def _report(log: Path, seen: int, progress: Callable[[int, float], None] | None,
            note: Callable[[str], None] | None = None) -> int:
    records = read_progress(log)
    curve = read_loss_curve(log, records)
    if progress:
        for step, loss in curve[seen:]:
            progress(step, loss)
    if note and not curve:  # before the first step: how far the frame encoding is
        encoded = [r for r in records if "prefill_done" in r]
        if encoded:
            note(f"encoding frames {encoded[-1]['prefill_done']}/{encoded[-1]['prefill_total']}")
    return len(curve)

"""How a training child reports its progress to the process that started it: one JSON object per line of its
log, after `PREFIX` — the step and loss of each of lerobot-train's metric logs, and how far the frame
encoding before the first step is. The parent reads these lines back; LeRobot's own human-readable lines are
left as they are, for people. Only a parent that reads them asks for them (`LINES_ENV`): a child whose output
goes to a person's console writes none."""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

PREFIX = "smolmem-progress "
LINES_ENV = "SMOLMEM_PROGRESS_LINES"  # "1": the parent reads this process's log back


def progress_line(**fields: float | int) -> str:
    return PREFIX + json.dumps(fields)


def report(**fields: float | int) -> None:
    """Write one progress line to this process's stdout (the child's log), when the parent reads it."""
    if os.environ.get(LINES_ENV) != "1":
        return
    sys.stdout.write(progress_line(**fields) + "\n")
    sys.stdout.flush()


def read_progress(log: Path) -> list[dict]:
    """Every progress line of a log, in order (none if the file does not exist yet)."""
    if not Path(log).is_file():
        return []
    out = []
    for line in Path(log).read_text(errors="replace").splitlines():
        if line.startswith(PREFIX):
            try:
                out.append(json.loads(line[len(PREFIX):]))
            except json.JSONDecodeError:  # a line being written as we read
                continue
    return out


class MetricsProgress(logging.Handler):
    """Turns lerobot-train's metric log records (its MetricsTracker, logged as the message object) into
    progress lines with the exact step and the loss."""

    def emit(self, record: logging.LogRecord) -> None:
        tracker = record.msg
        if type(tracker).__name__ != "MetricsTracker":
            return
        try:
            report(step=int(tracker.steps), loss=float(tracker.loss.avg))
        except (AttributeError, KeyError, TypeError, ValueError):
            return

"""`smolmem serve` and `smolmem run` as a user runs them: two processes, a token file, a twin."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

SMOLMEM = str(Path(sys.executable).parent / "smolmem")
ENV = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
TWIN = ["--robot", "so101_twin", "--robot.task=CueRecall", "--robot.image_size=64", "--robot.seed=3"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(proc, text: str, timeout: float = 120) -> str:
    seen = ""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        seen += line
        if text in line:
            return seen
    raise AssertionError(f"server never said {text!r}:\n{seen}{proc.stderr.read() if proc.poll() is not None else ''}")


@pytest.mark.slow
def test_a_twin_runs_against_a_served_policy_with_a_token(served_checkpoint, tmp_path):
    port, token = _free_port(), tmp_path / "token"
    server = subprocess.Popen([SMOLMEM, "serve", "--policy", str(served_checkpoint), "--port", str(port),
                               "--token-file", str(token)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=ENV)
    try:
        _wait_for(server, "Ctrl-C stops")
        assert token.stat().st_mode & 0o077 == 0  # the token written for us is private
        out = tmp_path / "run"
        proc = subprocess.run([SMOLMEM, "run", "--server", f"127.0.0.1:{port}", "--token-file", str(token), *TWIN,
                               "--episodes", "2", "--output", str(out), "--rerun", str(out / "run.rrd")],
                              capture_output=True, text=True, timeout=300, env=ENV)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "episode 1  seed 4" in proc.stdout and "/2 episodes succeeded" in proc.stdout
        run = json.loads((out / "run.json").read_text())
        assert run["mode"] == "async" and [e["seed"] for e in run["episodes"]] == [3, 4]
        assert all(e["steps"] == 160 and e["chunks"] > 0 for e in run["episodes"])
        assert (out / "run.rrd").stat().st_size > 10_000
        wrong = tmp_path / "wrong"
        wrong.write_text("not-the-servers-token-at-all\n")
        proc = subprocess.run([SMOLMEM, "run", "--server", f"127.0.0.1:{port}", "--token-file", str(wrong), *TWIN],
                              capture_output=True, text=True, timeout=300, env=ENV)
        assert proc.returncode == 2 and "UNAUTHENTICATED" in proc.stderr and "Traceback" not in proc.stderr
    finally:
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0


def test_serving_beyond_loopback_without_a_token_is_refused_at_start(served_checkpoint):
    proc = subprocess.run([SMOLMEM, "serve", "--policy", str(served_checkpoint), "--host", "0.0.0.0"],
                          capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 2 and "--token-file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_run_says_what_is_missing(served_checkpoint, tmp_path):
    cases = [([*TWIN], "--policy PATH"),
             (["--policy", str(served_checkpoint), "--robot", "so101_follower", "--robot.port=/dev/none"],
              "--episode-time-s"),
             (["--policy", str(served_checkpoint), "--robot", "so101_follower", "--robot.port=/dev/none",
               "--episode-time-s", "5"], "smolmem hw find"),
             (["--server", f"127.0.0.1:{_free_port()}", "--reconnect-s", "1", *TWIN], "no policy server answers")]
    for args, expected in cases:
        proc = subprocess.run([SMOLMEM, "run", *args], capture_output=True, text=True, timeout=120, env=ENV)
        assert proc.returncode == 2, (args, proc.stderr[-2000:])
        assert expected in proc.stderr and "Traceback" not in proc.stderr, proc.stderr

"""Helpers shared by the serving tests."""

from __future__ import annotations

import numpy as np


def frame_of(twin) -> dict[str, np.ndarray]:
    from smolmem.serve.control import robot_frame

    return robot_frame(twin, twin.get_observation())


class StillArm:
    """A LeRobot-shaped robot with no physics: 6 joints that go where they are sent, one 64 px camera whose
    image changes with the joints. For control-loop tests that must not spend CPU on a simulator."""

    name = "still_arm"
    motors = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")

    def __init__(self, size: int = 64):
        self.q = np.zeros(6, dtype=np.float32)
        self.size = size
        self.sent: list[np.ndarray] = []

    @property
    def observation_features(self) -> dict:
        return {**{f"{m}.pos": float for m in self.motors}, "top": (self.size, self.size, 3)}

    @property
    def action_features(self) -> dict:
        return {f"{m}.pos": float for m in self.motors}

    def get_observation(self) -> dict:
        obs = {f"{m}.pos": float(v) for m, v in zip(self.motors, self.q, strict=True)}
        obs["top"] = np.full((self.size, self.size, 3), int(abs(self.q[0])) % 256, dtype=np.uint8)
        return obs

    def send_action(self, action: dict) -> dict:
        self.q = np.array([action[f"{m}.pos"] for m in self.motors], dtype=np.float32)
        self.sent.append(self.q.copy())
        return action


class ScriptedPolicy:
    """A policy link that answers after `latency_s` with a ramp chunk starting at the frame's step."""

    def __init__(self, chunk: int = 10, latency_s: float = 0.0, observe_every: int = 0):
        from smolmem.serve.engine import PolicySpec

        self.spec = PolicySpec(policy_type="scripted", inputs={}, optional=frozenset(), action_dim=6,
                               chunk_size=chunk, observe_every=observe_every, memory=observe_every > 0)
        self.latency_s = latency_s
        self.acts: list[int] = []
        self.observes: list[int] = []

    def act(self, frame, step, episode_start=False, seed=0, task=""):
        import time

        from smolmem.serve.engine import Reply

        time.sleep(self.latency_s)
        self.acts.append(step)
        ramp = np.arange(step, step + self.spec.chunk_size, dtype=np.float32)
        return Reply(step=step, actions=np.repeat(ramp[:, None], 6, axis=1), compute_s=self.latency_s)

    def observe(self, frame, step, episode_start=False, seed=0, task=""):
        from smolmem.serve.engine import Reply

        self.observes.append(step)
        return Reply(step=step, actions=None, compute_s=0.0)

    def close(self) -> None:
        pass


def lerobot_train(dataset, out, *policy_args: str):
    """`lerobot-train` for two steps on `dataset` into `out`; returns the last checkpoint's pretrained_model."""
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run([str(Path(sys.executable).parent / "lerobot-train"), *policy_args,
                           "--policy.push_to_hub=false", "--policy.device=cpu",
                           f"--dataset.repo_id={dataset.repo_id}", f"--dataset.root={dataset.root}",
                           "--steps=2", "--batch_size=2", "--num_workers=0", f"--output_dir={out}", "--save_freq=2"],
                          capture_output=True, text=True, timeout=600, cwd=Path(out).parent)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return Path(out) / "checkpoints" / "last" / "pretrained_model"

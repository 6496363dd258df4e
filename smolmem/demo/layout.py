"""The demo's run folder: every path in it named once, and the names of its stages.

```
<output>/demo_state.json            finished stages (resume)     dataset/ dataset_pick_place/   recordings
<output>/train/<run>/ + <run>.log   lerobot-train runs and logs  dataset_pick_place_labelled/   kinematic labels
<output>/seeing/                    PickPlace's one checkpoint   perception/model/              layout perception
<output>/eval/<variant>/<task>/     smolmem eval outputs         prefix_cache/                  shared, then removed
<output>/results.json report.md rollouts.mp4 plots/             the report
```
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

TRAIN_PREFIX, EVAL_PREFIX = "train_", "eval_"
WORLD_MODEL = "world_model"


@dataclass(frozen=True)
class RunLayout:
    """Where each part of one demo run lives under `root`."""

    root: Path

    @property
    def state_file(self) -> Path:
        return self.root / "demo_state.json"

    @property
    def dataset(self) -> Path:
        return self.root / "dataset"

    @property
    def dataset_pick_place(self) -> Path:
        return self.root / "dataset_pick_place"  # what lerobot-record writes: cameras, joints, actions, tasks

    @property
    def dataset_labelled(self) -> Path:
        return self.root / "dataset_pick_place_labelled"  # + where the gripper closed and opened (environment_state)

    @property
    def perception(self) -> Path:
        return self.root / "perception"

    @property
    def perception_model(self) -> Path:
        return self.perception / "model"

    @property
    def prefix_cache(self) -> Path:
        return self.root / "prefix_cache"  # removed once every variant is trained

    @property
    def seeing_checkpoint(self) -> Path:
        return self.root / "seeing"  # the `seeing` policy with its perception inside: one checkpoint on pixels

    def run(self, name: str) -> Path:
        """A lerobot-train output folder (a variant, `seeing` or the world model)."""
        return self.root / "train" / name

    def train_log(self, name: str) -> Path:
        return self.root / "train" / f"{name}.log"

    def checkpoint(self, name: str) -> Path:
        """The pretrained_model folder a finished run leaves (what `run_lerobot_train` returns)."""
        return self.run(name) / "checkpoints" / "last" / "pretrained_model"

    def eval_dir(self, variant: str, task: str) -> Path:
        return self.eval_root / variant / task

    @property
    def eval_root(self) -> Path:
        return self.root / "eval"

    @property
    def plots(self) -> Path:
        return self.root / "plots"

    @property
    def results(self) -> Path:
        return self.root / "results.json"

    @property
    def report(self) -> Path:
        return self.root / "report.md"

    @property
    def rollouts(self) -> Path:
        return self.root / "rollouts.mp4"


def train_stage(name: str) -> str:
    return WORLD_MODEL if name == WORLD_MODEL else f"{TRAIN_PREFIX}{name}"


def eval_stage(variant: str, task: str) -> str:
    return f"{EVAL_PREFIX}{variant}_{task}"


def eval_of(stage: str, record: dict) -> tuple[str, str] | None:
    """(variant, task) of an evaluation stage's record; None for other stages. Records name both; a state file
    written before they did is read from the stage's name."""
    if not stage.startswith(EVAL_PREFIX):
        return None
    if "variant" in record and "task" in record:
        return record["variant"], record["task"]
    variant, task = stage.removeprefix(EVAL_PREFIX).rsplit("_", 1)
    return variant, task

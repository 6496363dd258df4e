"""The main job: record SO-101 twin demonstrations, train SmolMem with and without memory, evaluate, report.

CueRecall is learned from the images by the memory-on and memory-off policies. PickPlace runs on pixels by the
route that works on this machine (`perceived`): a PickPlace-only policy that reads the layout (where the named
cube and the goal are), and a small perception, trained on the twin's renders, that tells it the layout from
the first frame's cameras and instruction (notes/results-history.md). Without it, the two policies learn PickPlace
from the images beside CueRecall and get 0% on it.

Every stage writes its outputs under one folder and is marked done in `demo_state.json` only when it
finished, so re-running the same command continues where it stopped: recording resumes its dataset,
an interrupted training resumes from its last checkpoint, finished evaluations are kept.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from smolmem.demo.layout import WORLD_MODEL, RunLayout, eval_stage, train_stage
from smolmem.demo.plan import PERCEIVED, VARIANTS, DemoPlan
from smolmem.demo.recording import BackgroundRecording
from smolmem.errors import SmolMemError
from smolmem.paths import preflight_folder, write_atomic
from smolmem.schema import LAYOUT, task_id
from smolmem.training.policy_args import policy_args, train_args
from smolmem.training.presets import preset_args

logger = logging.getLogger(__name__)

REPO_ID = "smolmem/demo_so101"
PERCEIVED_REPO_ID = "smolmem/demo_so101_pick_place"
EVAL_SEED = 100_000  # held out: demonstrations use seeds 0, 1, 2, ...
MIN_FREE_MB = 5_000  # datasets, checkpoints and videos, plus ~3 GB of encoded prefixes shared by the variants

BASE_SETTINGS = {"device": "cpu", "push_to_hub": False}  # with --policy.type=smolmem, every training run


def _settings(plan: dict) -> dict:
    """What a resumed demo must match: the plan without the machine it ran on."""
    return {k: v for k, v in plan.items() if k != "numeric_path"}


class Demo:
    """Runs the stages of a plan in order, skipping the ones `demo_state.json` marks done."""

    def __init__(self, plan: DemoPlan, say: Callable[[str], None] = logger.info):
        self.plan = plan
        self.out = Path(plan.output)
        self.say = say
        self.layout = RunLayout(self.out)
        self.state_path = self.layout.state_file
        self.state = json.loads(self.state_path.read_text()) if self.state_path.is_file() else {}
        if self.state.get("plan") and _settings(self.state["plan"]) != _settings(self._plan_dict()):
            raise SmolMemError(f"{self.out} holds a demo with other settings ({self.state_path}): re-run with the "
                               "same options to resume it, or choose another --output")

    def _plan_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.plan).items() if k != "output"}

    def _mark(self, stage: str, info: dict) -> None:
        self.state["plan"] = self._plan_dict()
        self.state.setdefault("stages", {})[stage] = {**info, "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
        write_atomic(self.state_path, json.dumps(self.state, indent=2))

    def done(self, stage: str) -> bool:
        return stage in self.state.get("stages", {})

    # ------------------------------------------------------------------ checks before any work
    def preflight(self) -> None:
        preflight_folder(self.out, MIN_FREE_MB, "--output", "the demo")
        self.state.setdefault("plan", self._plan_dict())

    # ------------------------------------------------------------------ stages
    def record(self) -> None:
        from tqdm import tqdm

        from smolmem.sim.record import RecordConfig, record_dataset

        if self.done("record"):
            return
        root = self.layout.dataset
        total = sum(self.plan.episodes[t] for t in self.plan.tasks)
        bar = tqdm(total=total, desc="1/4 recording " + "+".join(self.plan.tasks), unit="ep")
        cfg = RecordConfig(repo_id=REPO_ID, root=root, task=self.plan.record_task(), episodes=total,
                           cue_cycle=self.plan.cue_cycle, resume=(root / "meta" / "info.json").is_file())
        try:
            ds = record_dataset(cfg, progress=lambda done, _t, _k: bar.update(done - bar.n))
        finally:
            bar.close()
        self._mark("record", {"root": str(root), "episodes": ds.meta.total_episodes, "frames": ds.meta.total_frames,
                              "seconds": bar.format_dict["elapsed"]})

    def start_recording_perceived(self) -> BackgroundRecording | None:
        """The PickPlace dataset in a second process, beside the CueRecall recording and the first training (one
        recording keeps only ~1.2 of the two cores busy); `finish_recording` waits for it."""
        from smolmem.sim.record import RecordConfig

        if not self.plan.perceived or self.done("record_perceived"):
            return None
        root = self.layout.dataset_pick_place
        cfg = RecordConfig(repo_id=PERCEIVED_REPO_ID, root=root, task="PickPlace", episodes=self.plan.perceived_episodes,
                           environment_state=LAYOUT, resume=(root / "meta" / "info.json").is_file())
        return BackgroundRecording(cfg, "1/4 recording PickPlace told the layout")

    def finish_recording(self, other: BackgroundRecording | None) -> None:
        if other is not None:
            other.wait()
            self._mark("record_perceived", {"root": str(other.root), **other.totals(), "seconds": other.seconds})

    def train_perception(self) -> Path:
        """The layout perception: a small CNN trained on the twin's rendered first frames, labelled by the sim."""
        from smolmem.perception.train import PerceptionTrainSpec, train_layout_perception

        folder = self.layout.perception
        if not self.done("perception"):
            p = self.plan
            self.say(f"3/4 training the layout perception: {p.perception_layouts} rendered layouts, "
                     f"{p.perception_steps} steps (about {p.estimate_s()['perception'] / 60:.0f} min)")
            shutil.rmtree(folder, ignore_errors=True)  # an interrupted run starts again (it is a few minutes)
            spec = PerceptionTrainSpec(output_dir=folder, task="PickPlace", layouts=p.perception_layouts,
                                       val_layouts=max(8, min(200, p.perception_layouts // 20)),
                                       steps=p.perception_steps, batch_size=p.perception_batch_size,
                                       eval_every=max(1, p.perception_steps))
            report = train_layout_perception(spec)
            self._mark("perception", {"seconds": report["render_s"] + report["train_s"], "steps": spec.steps,
                                      "layouts": spec.layouts, "held_out": report["held_out"],
                                      "model": str(self.layout.perception_model)})
        return self.layout.perception_model

    def train_perceived(self) -> None:
        """A PickPlace-only policy that reads the layout as one more token (memory off; whole chunks executed)."""
        from smolmem.training.lerobot_runs import run_lerobot_train

        stage = train_stage(PERCEIVED)
        if self.done(stage):
            return
        p = self.plan
        run = self.layout.run(PERCEIVED)
        steps = p.perceived_steps
        start = time.perf_counter()
        args = [*self._train_args(steps, PERCEIVED_REPO_ID, self.layout.dataset_pick_place),
                *policy_args(use_memory=False, use_world_model=False, use_environment_state=True, spatial_keypoints=8,
                             # the whole 50-action chunk: it grasps more often than 25 (notes/results-history.md)
                             n_action_steps=50, environment_state_ignore=list(p.perceived_ignore),
                             prefix_cache_every=p.perceived_prefix_every),
                *train_args(batch_size=p.perceived_batch_size)]
        checkpoint = run_lerobot_train(args, run, log=self.layout.train_log(PERCEIVED),
                                       progress=self._bar(f"3/4 training {PERCEIVED} (PickPlace told the layout)", steps),
                                       note=lambda text: self._active.set_postfix_str(text))
        self._close_bar()
        self._mark(stage, {"seconds": time.perf_counter() - start, "steps": steps, "batch_size": p.perceived_batch_size,
                           "checkpoint": str(checkpoint)})

    def _train_args(self, steps: int, repo_id: str = REPO_ID, dataset: Path | None = None) -> list[str]:
        return [f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset or self.layout.dataset}",
                "--policy.type=smolmem", *policy_args(**BASE_SETTINGS),
                *preset_args("nano-cpu"),  # what follows overrides it
                *policy_args(memory_group_size=self.plan.group_size, scheduler_warmup_steps=max(1, steps // 30),
                             scheduler_decay_steps=steps),
                *train_args(steps=steps, save_freq=steps if self.plan.quick else max(1, steps // 4),
                            log_freq=max(1, min(25, steps // 8)))]

    def train_world_model(self) -> Path:
        from smolmem.training.lerobot_runs import run_lerobot_train

        run = self.layout.run(WORLD_MODEL)
        if not self.done(train_stage(WORLD_MODEL)):
            steps = self.plan.world_model_steps
            start = time.perf_counter()
            self.say(f"2/4 world model: {steps} steps (about {self.plan.estimate_s()['world_model'] / 60:.0f} min)")
            run_lerobot_train([*self._train_args(steps), *policy_args(training_stage=WORLD_MODEL),
                               *train_args(batch_size=self.plan.batch_size)], run, log=self.layout.train_log(WORLD_MODEL),
                              progress=self._bar("2/4 world model", steps))
            self._close_bar()
            self._mark(train_stage(WORLD_MODEL), {"seconds": time.perf_counter() - start, "steps": steps})
        return self.layout.checkpoint(WORLD_MODEL)

    def train(self, variant: str, world_model: Path | None) -> None:
        from smolmem.training.lerobot_runs import run_lerobot_train
        from smolmem.training.prefill import SHARED_CACHE_ENV

        stage = train_stage(variant)
        if self.done(stage):
            return
        p = self.plan
        # memory off sees one frame per sample: a batch of batch x group frames keeps the frames per step equal
        batch = p.batch_size if variant != "memory_off" else p.batch_size * p.group_size
        run = self.layout.run(variant)
        start = time.perf_counter()
        wm = policy_args(world_model_path=str(world_model)) if world_model else policy_args(use_world_model=False)
        checkpoint = run_lerobot_train([*self._train_args(p.steps), *policy_args(**VARIANTS[variant]),
                                        *train_args(batch_size=batch), *wm],
                                       run, log=self.layout.train_log(variant),
                                       progress=self._bar(f"3/4 training {variant}", p.steps),
                                       env={SHARED_CACHE_ENV: str(self.layout.prefix_cache)},
                                       note=lambda text: self._active.set_postfix_str(text))
        self._close_bar()
        self._mark(stage, {"seconds": time.perf_counter() - start, "steps": p.steps, "batch_size": batch,
                           "checkpoint": str(checkpoint)})

    def evaluate(self, variant: str, task: str, perception: Path | None = None) -> None:
        from tqdm import tqdm

        from smolmem.evaluate.rollouts import EvalSpec, evaluate

        stage = eval_stage(variant, task)
        if self.done(stage):
            return
        p = self.plan
        spec = EvalSpec(policy_path=str(self.layout.checkpoint(variant)),
                        task=task_id("so101", task), episodes=p.eval_episodes, start_seed=EVAL_SEED, workers=p.eval_workers,
                        videos=p.videos, rerun=variant == "smolmem", label=variant,
                        layout_perception=str(perception) if perception else None,
                        output_dir=self.layout.eval_dir(variant, task))
        bar = tqdm(total=p.eval_episodes, desc=f"4/4 evaluating {variant} on {task}", unit="ep")
        info = evaluate(spec, lambda item: bar.update(1))
        bar.close()
        self._mark(stage, {"variant": variant, "task": task, "seconds": info["eval_s"], **info["summary"]})

    # ------------------------------------------------------------------ progress bars for subprocess training
    def _bar(self, desc: str, total: int):
        from tqdm import tqdm

        self._active = tqdm(total=total, desc=desc, unit="step")

        def progress(step: int, loss: float) -> None:
            if self._active.n == 0:  # the first logged step: time the steps, not the frame encoding before them
                self._active.reset(total=total)
            self._active.update(max(0, step - self._active.n))
            self._active.set_postfix(loss=f"{loss:.3f}")

        return progress

    def _close_bar(self) -> None:
        bar = getattr(self, "_active", None)
        if bar is not None:
            bar.update(bar.total - bar.n)
            bar.close()

    # ------------------------------------------------------------------ all of it
    def run(self) -> Path:
        from smolmem.demo.report import write_report

        self.preflight()
        est = self.plan.estimate_s()
        self.say(f"smolmem demo -> {self.out}  (estimated {sum(est.values()) / 60:.0f} min with the {self.plan.numeric_path} "
                 f"path, timed on a {self.plan.seconds.machine}: "
                 + ", ".join(f"{k} {v / 60:.1f}" for k, v in est.items()) + " min)")
        recording = self.start_recording_perceived()
        try:
            self.record()
            world_model = self.train_world_model() if self.plan.world_model else None
            for variant in self.plan.variants:
                self.train(variant, world_model)
        except BaseException:
            if recording is not None:
                recording.stop()
            raise
        self.finish_recording(recording)
        shutil.rmtree(self.layout.prefix_cache, ignore_errors=True)
        perception = None
        if self.plan.perceived:
            perception = self.train_perception()
            self.train_perceived()
        for variant, task in self.plan.runs():
            self.evaluate(variant, task, perception if variant == PERCEIVED else None)
        report = write_report(self.out, self.state, self.plan)
        self.say(f"report: {report}")
        return report

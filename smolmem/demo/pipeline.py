"""The main job: record SO-101 twin demonstrations, train SmolMem with and without memory, evaluate, report.

CueRecall is learned from the images by the memory-on and memory-off policies. PickPlace runs on pixels by the
route a real arm's recording allows (`seeing`): its own demonstrations recorded with only what lerobot-record
writes, labelled with where the gripper closed and opened (the arm's forward kinematics), a small perception
learnt from those frames and labels, and a PickPlace-only policy told the labels, joined in one checkpoint that
plain `lerobot-eval` runs (recipes/pixels_from_recording.sh is the same route). Nothing the simulator knows is
used in training or evaluation. Without it, the two policies learn PickPlace from the images beside CueRecall
and get 0% on it.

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
from smolmem.demo.plan import SEEING, VARIANTS, DemoPlan
from smolmem.demo.recording import BackgroundRecording
from smolmem.errors import SmolMemError
from smolmem.paths import preflight_folder, write_atomic
from smolmem.schema import task_id
from smolmem.training.policy_args import policy_args, train_args
from smolmem.training.presets import preset_args

logger = logging.getLogger(__name__)

REPO_ID = "smolmem/demo_so101"
PICK_PLACE_REPO_ID = "smolmem/demo_so101_pick_place"
LABELLED_REPO_ID = f"{PICK_PLACE_REPO_ID}_kinematic"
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
        start = time.perf_counter()  # not the bar's clock: TQDM_DISABLE=1 stops it
        try:
            ds = record_dataset(cfg, progress=lambda done, _t, _k: bar.update(done - bar.n))
        finally:
            bar.close()
        self._mark("record", {"root": str(root), "episodes": ds.meta.total_episodes, "frames": ds.meta.total_frames,
                              "seconds": time.perf_counter() - start})

    def start_recording_pick_place(self) -> BackgroundRecording | None:
        """The PickPlace dataset in a second process, beside the CueRecall recording and the first training (one
        recording keeps only ~1.2 of the two cores busy); `finish_recording` waits for it. It holds what
        lerobot-record writes on a real arm: cameras, joints, actions, task strings."""
        from smolmem.sim.record import RecordConfig

        if not self.plan.seeing or self.done("record_pick_place"):
            return None
        root = self.layout.dataset_pick_place
        cfg = RecordConfig(repo_id=PICK_PLACE_REPO_ID, root=root, task="PickPlace", episodes=self.plan.seeing_episodes,
                           resume=(root / "meta" / "info.json").is_file())
        return BackgroundRecording(cfg, "1/4 recording PickPlace")

    def finish_recording(self, other: BackgroundRecording | None) -> None:
        if other is not None:
            other.wait()
            self._mark("record_pick_place", {"root": str(other.root), **other.totals(), "seconds": other.seconds})

    def label(self) -> None:
        """A copy of the PickPlace recording labelled with where the gripper closed on the cube and opened over
        the goal, by forward kinematics of the recorded joints."""
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from smolmem.perception.kinematic import write_kinematic_dataset

        if self.done("label"):
            return
        out = self.layout.dataset_labelled
        start = time.perf_counter()
        if not (out / "meta" / "info.json").is_file():  # written whole or not at all
            self.say("3/4 labelling the PickPlace recording with where the gripper closed and opened")
            source = LeRobotDataset(PICK_PLACE_REPO_ID, root=self.layout.dataset_pick_place)
            write_kinematic_dataset(source, out, "so101", repo_id=LABELLED_REPO_ID)
        self._mark("label", {"root": str(out), "seconds": time.perf_counter() - start})

    def train_perception(self) -> Path:
        """The layout perception: a small CNN learnt from the labelled recording's frames, the top camera calibrated."""
        from smolmem.perception.train import recording_spec, train_layout_perception

        folder = self.layout.perception
        if not self.done("perception"):
            p = self.plan
            self.say(f"3/4 training the layout perception on the recording: {p.perception_steps} steps "
                     f"(about {p.estimate_s()['perception'] / 60:.0f} min)")
            shutil.rmtree(folder, ignore_errors=True)  # an interrupted run starts again (it is a few minutes)
            spec = recording_spec(folder, self.layout.dataset_labelled, repo_id=LABELLED_REPO_ID,
                                  steps=p.perception_steps, batch_size=p.perception_batch_size,
                                  eval_every=max(1, p.perception_steps))
            report = train_layout_perception(spec)
            self._mark("perception", {"seconds": report["render_s"] + report["train_s"], "steps": spec.steps,
                                      "training_frames": report["training_frames"],
                                      "held_out_episodes": report["held_out_layouts"], "held_out": report["held_out"],
                                      "model": str(self.layout.perception_model)})
        return self.layout.perception_model

    def train_seeing(self) -> None:
        """A PickPlace-only policy told the kinematic layout as one more token (memory off; whole chunks executed)."""
        from smolmem.training.lerobot_runs import run_lerobot_train

        stage = train_stage(SEEING)
        if self.done(stage):
            return
        p = self.plan
        run = self.layout.run(SEEING)
        steps = p.seeing_steps
        start = time.perf_counter()
        args = [*self._train_args(steps, LABELLED_REPO_ID, self.layout.dataset_labelled),
                *policy_args(use_memory=False, use_world_model=False, use_environment_state=True, spatial_keypoints=8,
                             # the whole 50-action chunk: it grasps more often than 25 (notes/results-history.md)
                             n_action_steps=50, environment_state_ignore=list(p.seeing_ignore),
                             prefix_cache_every=p.seeing_prefix_every, weight_average_decay=p.seeing_weight_average,
                             inference_noise_scale=p.seeing_noise_scale),
                *train_args(batch_size=p.seeing_batch_size)]
        checkpoint = run_lerobot_train(args, run, log=self.layout.train_log(SEEING),
                                       progress=self._bar(f"3/4 training {SEEING} (PickPlace told the labels)", steps),
                                       note=lambda text: self._active.set_postfix_str(text))
        self._close_bar()
        self._mark(stage, {"seconds": time.perf_counter() - start, "steps": steps, "batch_size": p.seeing_batch_size,
                           "checkpoint": str(checkpoint)})

    def attach(self, perception: Path) -> Path:
        """The policy and its perception as one checkpoint: what `lerobot-eval --policy.path` runs on pixels."""
        from smolmem.perception.attach import attach_to_checkpoint

        out = self.layout.seeing_checkpoint
        if not out.is_dir():  # written whole or not at all
            attach_to_checkpoint(self.layout.checkpoint(SEEING), perception, out)
        return out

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

    def evaluate(self, variant: str, task: str) -> None:
        from tqdm import tqdm

        from smolmem.evaluate.rollouts import EvalSpec, evaluate

        stage = eval_stage(variant, task)
        if self.done(stage):
            return
        p = self.plan
        policy = self.layout.seeing_checkpoint if variant == SEEING else self.layout.checkpoint(variant)
        spec = EvalSpec(policy_path=str(policy), task=task_id("so101", task), episodes=p.eval_episodes,
                        start_seed=EVAL_SEED, workers=p.eval_workers, videos=p.videos, rerun=variant == "smolmem",
                        label=variant, output_dir=self.layout.eval_dir(variant, task))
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
        recording = self.start_recording_pick_place()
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
        if self.plan.seeing:
            self.label()
            perception = self.train_perception()
            self.train_seeing()
            self.attach(perception)
        for variant, task in self.plan.runs():
            self.evaluate(variant, task)
        report = write_report(self.out, self.state, self.plan)
        self.say(f"report: {report}")
        return report

"""The main job: record SO-101 twin demonstrations, train SmolMem with and without memory, evaluate, report.

CueRecall is learned from the images by the memory-on and memory-off policies. PickPlace runs on pixels by the
route that works on this machine (`perceived`): a PickPlace-only policy that reads the layout (where the named
cube and the goal are), and a small perception, trained on the twin's renders, that tells it the layout from
the first frame's cameras and instruction (docs/results.md). Without it, the two policies learn PickPlace
from the images beside CueRecall and get 0% on it.

Every stage writes its outputs under one folder and is marked done in `demo_state.json` only when it
finished, so re-running the same command continues where it stopped: recording resumes its dataset,
an interrupted training resumes from its last checkpoint, finished evaluations are kept.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from smolmem.demo.plan import PERCEIVED, VARIANTS, DemoPlan
from smolmem.errors import SmolMemError
from smolmem.paths import write_atomic
from smolmem.training.presets import preset_args

logger = logging.getLogger(__name__)

REPO_ID = "smolmem/demo_so101"
PERCEIVED_REPO_ID = "smolmem/demo_so101_pick_place"
STATE_FILE = "demo_state.json"
EVAL_SEED = 100_000  # held out: demonstrations use seeds 0, 1, 2, ...
MIN_FREE_MB = 5_000  # datasets, checkpoints and videos, plus ~3 GB of encoded prefixes shared by the variants
PREFIX_CACHE = "prefix_cache"  # removed once every variant is trained

BASE_ARGS = ["--policy.type=smolmem", "--policy.device=cpu", "--policy.push_to_hub=false"]


def _record_child(cfg, done, errors) -> None:
    """A spawned process's recording; its progress goes to `done`, a failure's message to `errors`."""
    from smolmem.sim.record import record_dataset

    def progress(n: int, _total: int, _kept: bool) -> None:
        done.value = n

    try:
        record_dataset(cfg, progress=progress)
    except KeyboardInterrupt:  # the parent stopped it, or Ctrl-C: every finished episode is kept
        raise SystemExit(130) from None
    except Exception as err:  # noqa: BLE001 - the parent reports it
        errors.put(f"{type(err).__name__}: {err}")
        raise SystemExit(1) from None


class BackgroundRecording:
    """A dataset recorded in a second process, with a progress bar the parent updates. The process is spawned,
    so a script that runs a `Demo` itself needs Python's `if __name__ == "__main__":` guard (the CLI has it)."""

    def __init__(self, cfg, desc: str):
        import multiprocessing as mp

        from tqdm import tqdm

        ctx = mp.get_context("spawn")  # a fresh interpreter: MuJoCo's GL context and torch threads are its own
        self.root = Path(cfg.root)
        self.done, self.errors = ctx.Value("i", 0), ctx.Queue()
        self.bar = tqdm(total=cfg.episodes, desc=desc, unit="ep", position=1)
        self.process = ctx.Process(target=_record_child, args=(cfg, self.done, self.errors), daemon=True)
        self.started = time.perf_counter()
        self.seconds: float | None = None  # how long it recorded, once it has ended
        self.process.start()
        self._watch = threading.Thread(target=self._follow, daemon=True)
        self._watch.start()

    def _follow(self) -> None:
        while self.process.is_alive():
            self.process.join(timeout=1.0)
            self.bar.update(self.done.value - self.bar.n)
        self.seconds = time.perf_counter() - self.started
        self.bar.close()

    def wait(self) -> None:
        self.process.join()
        self._watch.join()  # it updates and closes the bar
        if self.process.exitcode != 0:
            why = self.errors.get() if not self.errors.empty() else f"exit code {self.process.exitcode}"
            raise SmolMemError(f"recording the PickPlace demonstrations into {self.root} failed ({why}); re-run "
                               "the same command to resume it")

    def stop(self) -> None:
        """Interrupt it as Ctrl-C would: the episodes it finished are kept for a resume."""
        if self.process.is_alive():
            os.kill(self.process.pid, signal.SIGINT)
        self.process.join(timeout=60)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self._watch.join()  # it closes the bar

    def totals(self) -> dict:
        info = json.loads((self.root / "meta" / "info.json").read_text())
        return {"episodes": info["total_episodes"], "frames": info["total_frames"]}


def _settings(plan: dict) -> dict:
    """What a resumed demo must match: the plan without the machine it ran on."""
    return {k: v for k, v in plan.items() if k != "numeric_path"}


class Demo:
    """Runs the stages of a plan in order, skipping the ones `demo_state.json` marks done."""

    def __init__(self, plan: DemoPlan, say: Callable[[str], None] = logger.info):
        self.plan = plan
        self.out = Path(plan.output)
        self.say = say
        self.state_path = self.out / STATE_FILE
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
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=self.out):
                pass
        except OSError as err:
            raise SmolMemError(f"cannot write to {self.out} ({err.strerror}): choose an --output folder you can "
                               "write to") from err
        free_mb = shutil.disk_usage(self.out).free / 2**20
        if free_mb < MIN_FREE_MB:
            raise SmolMemError(f"only {free_mb:.0f} MB free at {self.out}; the demo needs about {MIN_FREE_MB} MB: "
                               "free some space or choose another --output")
        self.state.setdefault("plan", self._plan_dict())

    # ------------------------------------------------------------------ stages
    def record(self) -> None:
        from tqdm import tqdm

        from smolmem.sim.record import RecordConfig, record_dataset

        if self.done("record"):
            return
        root = self.out / "dataset"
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
        root = self.out / "dataset_pick_place"  # labelled with the first frame's layout (environment_state)
        cfg = RecordConfig(repo_id=PERCEIVED_REPO_ID, root=root, task="PickPlace", episodes=self.plan.perceived_episodes,
                           environment_state="layout", resume=(root / "meta" / "info.json").is_file())
        return BackgroundRecording(cfg, "1/4 recording PickPlace told the layout")

    def finish_recording(self, other: BackgroundRecording | None) -> None:
        if other is not None:
            other.wait()
            self._mark("record_perceived", {"root": str(other.root), **other.totals(), "seconds": other.seconds})

    def train_perception(self) -> Path:
        """The layout perception: a small CNN trained on the twin's rendered first frames, labelled by the sim."""
        from smolmem.perception.train import PerceptionTrainSpec, train_layout_perception

        folder = self.out / "perception"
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
                                      "model": str(folder / "model")})
        return folder / "model"

    def train_perceived(self) -> None:
        """A PickPlace-only policy that reads the layout as one more token (memory off; whole chunks executed)."""
        from smolmem.training.lerobot_runs import run_lerobot_train

        stage = f"train_{PERCEIVED}"
        if self.done(stage):
            return
        p = self.plan
        run = self.out / "train" / PERCEIVED
        steps = p.perceived_steps
        start = time.perf_counter()
        args = [*self._train_args(steps, PERCEIVED_REPO_ID, "dataset_pick_place"), "--policy.use_memory=false",
                "--policy.use_world_model=false", "--policy.use_environment_state=true", "--policy.spatial_keypoints=8",
                # the whole 50-action chunk: it grasps more often than 25 (docs/results.md)
                "--policy.n_action_steps=50", f"--batch_size={p.perceived_batch_size}",
                f"--policy.environment_state_ignore={json.dumps(p.perceived_ignore)}",
                f"--policy.prefix_cache_every={p.perceived_prefix_every}"]
        run_lerobot_train(args, run, log=run.parent / f"{PERCEIVED}.log",
                          progress=self._bar(f"3/4 training {PERCEIVED} (PickPlace told the layout)", steps),
                          note=lambda text: self._active.set_postfix_str(text))
        self._close_bar()
        self._mark(stage, {"seconds": time.perf_counter() - start, "steps": steps, "batch_size": p.perceived_batch_size,
                           "checkpoint": str(run / "checkpoints" / "last" / "pretrained_model")})

    def _train_args(self, steps: int, repo_id: str = REPO_ID, dataset: str = "dataset") -> list[str]:
        return [f"--dataset.repo_id={repo_id}", f"--dataset.root={self.out / dataset}", *BASE_ARGS,
                *preset_args("nano-cpu"), f"--policy.memory_group_size={self.plan.group_size}",
                f"--steps={steps}", f"--save_freq={steps if self.plan.quick else max(1, steps // 4)}",
                f"--log_freq={max(1, min(25, steps // 8))}",
                f"--policy.scheduler_warmup_steps={max(1, steps // 30)}", f"--policy.scheduler_decay_steps={steps}"]

    def train_world_model(self) -> Path:
        from smolmem.training.lerobot_runs import run_lerobot_train

        run = self.out / "train" / "world_model"
        if not self.done("world_model"):
            steps = self.plan.world_model_steps
            start = time.perf_counter()
            self.say(f"2/4 world model: {steps} steps (about {self.plan.estimate_s()['world_model'] / 60:.0f} min)")
            run_lerobot_train([*self._train_args(steps), "--policy.training_stage=world_model",
                               f"--batch_size={self.plan.batch_size}"], run, log=run.parent / "world_model.log",
                              progress=self._bar("2/4 world model", steps))
            self._close_bar()
            self._mark("world_model", {"seconds": time.perf_counter() - start, "steps": steps})
        return run / "checkpoints" / "last" / "pretrained_model"

    def train(self, variant: str, world_model: Path | None) -> None:
        from smolmem.training.lerobot_runs import run_lerobot_train
        from smolmem.training.prefill import SHARED_CACHE_ENV

        stage = f"train_{variant}"
        if self.done(stage):
            return
        p = self.plan
        # memory off sees one frame per sample: a batch of batch x group frames keeps the frames per step equal
        batch = p.batch_size if variant != "memory_off" else p.batch_size * p.group_size
        run = self.out / "train" / variant
        start = time.perf_counter()
        wm = f"--policy.world_model_path={world_model}" if world_model else "--policy.use_world_model=false"
        run_lerobot_train([*self._train_args(p.steps), *VARIANTS[variant], f"--batch_size={batch}", wm], run,
                          log=run.parent / f"{variant}.log",
                          progress=self._bar(f"3/4 training {variant}", p.steps),
                          env={SHARED_CACHE_ENV: str(self.out / PREFIX_CACHE)},
                          note=lambda text: self._active.set_postfix_str(text))
        self._close_bar()
        self._mark(stage, {"seconds": time.perf_counter() - start, "steps": p.steps, "batch_size": batch,
                           "checkpoint": str(run / "checkpoints" / "last" / "pretrained_model")})

    def evaluate(self, variant: str, task: str, perception: Path | None = None) -> None:
        from tqdm import tqdm

        from smolmem.evaluate.rollouts import EvalSpec, evaluate

        stage = f"eval_{variant}_{task}"
        if self.done(stage):
            return
        p = self.plan
        spec = EvalSpec(policy_path=str(self.out / "train" / variant / "checkpoints" / "last" / "pretrained_model"),
                        task=f"SO101{task}-v0", episodes=p.eval_episodes, start_seed=EVAL_SEED, workers=p.eval_workers,
                        videos=p.videos, rerun=variant == "smolmem", label=variant,
                        layout_perception=str(perception) if perception else None,
                        output_dir=self.out / "eval" / variant / task)
        bar = tqdm(total=p.eval_episodes, desc=f"4/4 evaluating {variant} on {task}", unit="ep")
        info = evaluate(spec, lambda item: bar.update(1))
        bar.close()
        self._mark(stage, {"seconds": info["eval_s"], **info["summary"]})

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
        shutil.rmtree(self.out / PREFIX_CACHE, ignore_errors=True)
        perception = None
        if self.plan.perceived:
            perception = self.train_perception()
            self.train_perceived()
        for variant, task in self.plan.runs():
            self.evaluate(variant, task, perception if variant == PERCEIVED else None)
        report = write_report(self.out, self.state, self.plan)
        self.say(f"report: {report}")
        return report

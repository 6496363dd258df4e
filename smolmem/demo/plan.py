"""The demo's plan: how much it records, trains and evaluates, and how long that takes on this CPU.

The time model is per numeric path (`smolmem.numerics`): the seconds each stage takes on a 2-core machine
that trains in bf16 (native bf16: an AMX Xeon) and on one that trains in fp32 (AVX2 only: an AMD EPYC), as
measured by whole demo runs (`benchmarks/results/demo_*.json`). `plan_for` sizes a plan to a time budget
with the model of the machine it runs on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.numerics import BF16, CpuReport, choose_path

SEEING = "seeing"  # the variant name of the PickPlace checkpoint that sees the layout itself
# each variant's SmolMemConfig settings (the demo's controls differ in these alone)
VARIANTS: dict[str, dict[str, object]] = {"smolmem": {"use_memory": True},
                                          "memory_off": {"use_memory": False, "keep_streams": True}}
FRAMES_PER_EPISODE = {"CueRecall": 114, "PickPlace": 141}


@dataclass(frozen=True)
class StageSeconds:
    """Seconds per unit of work of each stage on one kind of 2-core machine (nothing else running; a machine's
    speed varies by ~10%). The first training run encodes every frame's frozen prefix before its steps and
    saves it (smolmem.training.prefill); the others read it back."""

    machine: str
    record_per_episode: dict[str, float]
    # Two datasets recorded in two processes (one keeps ~1.2 of the 2 cores busy): each at this times its time
    # alone; what is left of the second beside a training run adds this fraction of its time
    record_beside_another: float
    record_beside_training: float
    train_start: float
    prefill_per_frame: float
    prefix_share_per_frame: float  # writing the encoded prefixes, or reading them back
    step: dict[str, float]  # per variant
    seeing_step: float  # batch 32, memory off, one frame a sample, weights averaged
    label_per_episode: float  # forward kinematics of the joints, and writing the labelled copy
    perception_read_per_episode: float  # decoding the frames before the grasp
    perception_step: float  # batch 32, calibrated: shifted, relocated, the object found again, the arm's tool
    world_model_step: float
    world_model_slowdown: float
    eval_per_episode: dict[str, float]  # per worker
    overhead: float  # report, plots, video concatenation


# The Xeon's default demo runs in benchmarks/results/ (demo_default_*.json). PickPlace's labelling, perception and
# `seeing` policy from the demo's run on an AMD EPYC Zen 5 with AVX-512 BF16 (demo_default_seeing_bf16_avx512.json:
# 24.9 min there); `seeing_step` is fitted so that the stage takes its 6.8 minutes with the Xeon's prefill constant.
# Both perception steps are that run's (and the Zen 2's) times 0.74, what the wrist stem's pooling saved a step
# when the two were timed in the same minute (pick_place_perception_steps.json)
BF16_SECONDS = StageSeconds(
    machine="2-core Intel Xeon with AMX or AMD EPYC Zen 5 (bf16)", record_per_episode={"CueRecall": 1.2, "PickPlace": 1.6},
    record_beside_another=1.3, record_beside_training=0.4, train_start=20, prefill_per_frame=0.013,
    prefix_share_per_frame=0.0012, step={"smolmem": 0.37, "memory_off": 0.17}, seeing_step=0.13,
    label_per_episode=0.01, perception_read_per_episode=0.034, perception_step=0.069, world_model_step=0.45,
    world_model_slowdown=1.6,
    eval_per_episode={"CueRecall": 1.6, "PickPlace": 1.8}, overhead=20)
# benchmarks/results/demo_default_fp32_avx2.json (the world model's step is the bf16 one scaled by the policy steps'
# ratio: not measured on this kind of machine); PickPlace's labelling, perception and policy from the demo's run
# with them (demo_default_seeing_fp32_avx2.json, a Zen 2: 65.6 min against 66.6 estimated)
FP32_SECONDS = replace(
    BF16_SECONDS, machine="2-core AMD EPYC, AVX2 only (fp32)", record_per_episode={"CueRecall": 2.0, "PickPlace": 2.4},
    prefill_per_frame=0.033, step={"smolmem": 1.3, "memory_off": 0.53}, seeing_step=0.53,
    label_per_episode=0.04, perception_read_per_episode=0.9, perception_step=0.104, world_model_step=1.6,
    eval_per_episode={"CueRecall": 2.7, "PickPlace": 2.8})
SECONDS = {BF16: BF16_SECONDS, "float32": FP32_SECONDS}


def stage_seconds(numeric_path: str) -> StageSeconds:
    return SECONDS.get(numeric_path, FP32_SECONDS)


@dataclass
class DemoPlan:
    """How much the demo does; `plan_for` sizes it to a time budget."""

    output: Path
    # The tasks the memory-on and memory-off policies train and are evaluated on. PickPlace joins them only
    # without `seeing`: from the images alone it stays at 0% in every run (notes/results-history.md).
    tasks: tuple[str, ...] = ("CueRecall",)
    # CueRecall gets three times PickPlace's demonstrations, recorded cue-cycled: each layout once per spot
    # (25 layouts x K=3 cues), so that only the cue tells the target. With 30 layouts drawn at random the
    # policy fits them by memorising layouts, and memory on and off both stay near chance (notes/results-history.md).
    episodes: dict[str, int] = field(default_factory=lambda: {"CueRecall": 75, "PickPlace": 25})
    cue_cycle: bool = True
    # CueRecall alone: 800 steps show it about as many CueRecall samples as 1100 beside PickPlace's 30% of the
    # frames; 1000 got 90 of 100 held-out seeds (notes/results-history.md)
    steps: int = 800
    # The world model's imagination made policy training ~60% slower on a 2-core CPU (Conveyor: 13.4 against
    # 8.5 min, measured before its tokens were cached with the prefix), which does not fit the default 25
    # minutes: on with --world-model.
    world_model: bool = False
    world_model_steps: int = 100
    batch_size: int = 7  # x group 5 = 35 frames a step, about the cost of 8 x 4 (memory reads grow with G)
    group_size: int = 5
    eval_episodes: int = 30
    eval_workers: int = 2
    videos: int = 1
    budget_minutes: float | None = None
    quick: bool = False
    # The numeric path of the machine it runs on (bfloat16 or float32): the time model its estimates use. Not
    # part of what a resumed run must match (a demo may continue on another machine).
    numeric_path: str = BF16
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    # PickPlace on pixels (the `seeing` variant), trained on nothing a real arm's recording lacks: its own
    # demonstrations (cameras, joints, actions, task strings) labelled with where the gripper closed and opened
    # (forward kinematics of the joints), a perception learnt from those frames and labels, a policy told the
    # labels, both in one checkpoint (the route of recipes/pixels_from_recording.sh, with its settings).
    # `seeing_ignore` holds told values at their mean (the grasp height: the same for every cube).
    seeing: bool = True
    seeing_episodes: int = 200  # 100: 58/100 on the validation block, against 78/100 (docs/results.md)
    # 1200, not 1600, pays for the perception's 2000 steps: with that perception 74/100 against 77/100 on the
    # validation block (pick_place_perception_steps.json)
    seeing_steps: int = 1200
    seeing_batch_size: int = 32
    seeing_ignore: list[str] = field(default_factory=lambda: ["object.z"])
    # the prefill encodes every 4th frame, the three after it reuse it: the same policy trained so got 70/100
    # against 68/100 with every other frame (validation, zero noise), for ~40% less encoding
    seeing_prefix_every: int = 4
    seeing_weight_average: float = 0.995  # four training seeds: 77-83/100 averaged against 61-85/100 plain
    # Each chunk's flow from zero noise (the checkpoint's inference_noise_scale; training is unchanged): chosen on
    # the validation block (the Zen 5 demo's checkpoint 68/100 against 63/100 from the noise it was trained with),
    # then 124/200 against 107/200 on the test block (benchmarks/results/pick_place_noise_scale.json)
    seeing_noise_scale: float = 0.0
    # three seeds at 2000 steps 73-77/100, at 1000 63-72/100 (the same policy; pick_place_perception_steps.json),
    # the wrist stem at a quarter of its pixels (perception.tuned.RECORDING_STEM_POOL) to pay for half of them
    perception_steps: int = 2000
    perception_batch_size: int = 32

    def record_task(self) -> str:
        """RecordConfig's task string: the tasks' turns in the ratio of their episode counts."""
        g = math.gcd(*(self.episodes[t] for t in self.tasks))
        return ",".join(f"{t}:{self.episodes[t] // g}" for t in self.tasks)

    @property
    def seconds(self) -> StageSeconds:
        return stage_seconds(self.numeric_path)

    def estimate_s(self) -> dict[str, float]:
        """Seconds per stage on this plan's kind of machine."""
        s = self.seconds
        record = sum(s.record_per_episode[t] * self.episodes[t] for t in self.tasks)
        frames = sum(FRAMES_PER_EPISODE[t] * self.episodes[t] for t in self.tasks)
        train = {v: s.train_start + (s.prefill_per_frame if i == 0 else 0) * frames
                 + s.prefix_share_per_frame * frames + s.step[v] * self.steps for i, v in enumerate(self.variants)}
        evals = sum(s.eval_per_episode[t] * self.eval_episodes for t in self.tasks) * len(self.variants)
        wm = s.world_model_step * self.world_model_steps if self.world_model else 0.0
        factor = s.world_model_slowdown if self.world_model else 1.0
        seeing = {}
        if self.seeing:
            n = self.seeing_episodes
            # the CueRecall recording is slowed by the PickPlace one beside it; what the PickPlace one still
            # has to do after it, it does beside the first training run, which it slows by less
            record *= s.record_beside_another
            rest = s.record_per_episode["PickPlace"] * s.record_beside_another * n - record
            record += s.record_beside_training * max(0.0, rest)
            seeing = {"label": s.label_per_episode * n,
                      "perception": s.perception_read_per_episode * n + s.perception_step * self.perception_steps,
                      f"train {SEEING}": s.train_start + s.prefill_per_frame * FRAMES_PER_EPISODE["PickPlace"] * n
                      / self.seeing_prefix_every + s.seeing_step * self.seeing_steps}
            evals += s.eval_per_episode["PickPlace"] * self.eval_episodes
        return {"record": record, "world_model": wm, **{f"train {v}": s * factor for v, s in train.items()},
                **seeing, "evaluate": evals / max(1, self.eval_workers), "overhead": s.overhead}

    def runs(self) -> list[tuple[str, str]]:
        """(variant, task) of every evaluation, in the report's order."""
        pairs = [(v, t) for v in self.variants for t in self.tasks]
        return pairs + ([(SEEING, "PickPlace")] if self.seeing else [])


def plan_for(output: Path, budget_minutes: float | None = None, quick: bool = False,
             world_model: bool = False, seeing: bool = True, cpu: CpuReport | None = None) -> DemoPlan:
    """The default plan, a few-minute smoke run (`quick`), or one scaled to a budget with the time model of
    `cpu` (this machine by default). Without `seeing`, PickPlace is learned from images by the memory-on and
    memory-off policies, beside CueRecall."""
    tasks = ("CueRecall",) if seeing else ("CueRecall", "PickPlace")
    path = choose_path(cpu).dtype
    if quick:
        return DemoPlan(output=output, tasks=tasks, episodes={"CueRecall": 3, "PickPlace": 1}, steps=8,
                        world_model=world_model, world_model_steps=4, batch_size=2, eval_episodes=2, eval_workers=2,
                        quick=True, seeing_episodes=3, seeing_steps=4, seeing_batch_size=4, perception_steps=3,
                        perception_batch_size=8, seeing=seeing, numeric_path=path)
    plan = DemoPlan(output=output, tasks=tasks, world_model=world_model, seeing=seeing, numeric_path=path,
                    steps=DemoPlan.steps if seeing else 1300)  # images-only: CueRecall shares the steps
    if budget_minutes is None:
        return plan
    if budget_minutes < 5:
        raise SmolMemError(f"--budget-minutes {budget_minutes:g} is too short for a real run: use at least 5, "
                           "or --quick for a smoke test")
    scale = budget_minutes * 60 / sum(plan.estimate_s().values())
    plan.budget_minutes = budget_minutes
    layouts = max(4, min(100, round(25 * scale ** 0.5)))
    plan.episodes = {"CueRecall": 3 * layouts, "PickPlace": layouts}
    plan.eval_episodes = max(10, min(100, round(30 * scale ** 0.5)))
    plan.seeing_episodes = max(20, min(400, round(plan.seeing_episodes * scale ** 0.5)))
    plan.seeing_steps = max(100, round(plan.seeing_steps * scale))
    plan.perception_steps = max(100, round(plan.perception_steps * scale))
    s = plan.seconds
    per_step = sum(s.step[v] for v in plan.variants) * (s.world_model_slowdown if world_model else 1.0)
    fixed = sum(plan.estimate_s().values()) - per_step * plan.steps  # everything but the training steps
    plan.steps = max(50, int((budget_minutes * 60 - fixed) / per_step))
    return plan

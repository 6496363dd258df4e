"""`smolmem demo --quick` end to end: interrupted, resumed, and its artifacts load and agree with the JSON."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def _sigint_as_in_a_terminal() -> None:
    """A CI shell may start us in the background with SIGINT ignored, which the child would inherit."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _stages(out: Path) -> dict:
    path = out / "demo_state.json"
    return json.loads(path.read_text()).get("stages", {}) if path.is_file() else {}


@pytest.mark.slow
def test_quick_demo_resumes_after_interruption_and_writes_a_consistent_report(tmp_path):
    out = tmp_path / "demo"
    cmd = [str(BIN / "smolmem"), "demo", "--quick", "--world-model", "--output", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_as_in_a_terminal)
    deadline = time.time() + 600
    while "world_model" not in _stages(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(1)
    assert proc.poll() is None, proc.communicate()[1][-3000:]
    time.sleep(3)  # inside the first policy training run
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 130 and "re-run the same command" in err and "Traceback" not in err
    before = _stages(out)
    assert "record" in before and "train_smolmem" not in before

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]
    console = done.stdout + done.stderr  # smolmem's own lines: no library chatter from any process it spawned
    for chatter in ("Map:", "[mp4 @", "Starting second pass", "Svt[info]", "Loading checkpoint shards",
                    "Loaded pretrained weights", "Loading weights from local directory"):
        assert chatter not in console, f"{chatter!r} on the console:\n{console[-2000:]}"
    after = _stages(out)
    assert after["record"] == before["record"] and after["world_model"] == before["world_model"]  # not redone
    for name in ("report.md", "results.json", "plots/success.png", "plots/loss.png", "rollouts.mp4"):
        assert (out / name).stat().st_size > 0, name
    assert list((out / "eval" / "smolmem" / "CueRecall" / "rerun").glob("*.rrd"))
    # memory on encoded every frame before its first step; memory off (same frozen parts) read them back
    assert "prefill: all" in (out / "train" / "smolmem.log").read_text()
    assert '{"step": ' in (out / "train" / "smolmem.log").read_text()  # the child's structured progress lines
    assert "prefill: read" in (out / "train" / "memory_off.log").read_text()
    assert not (out / "prefix_cache").exists()  # ~245 KB per frame, removed once both variants are trained

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    ds = LeRobotDataset("smolmem/demo_so101", root=out / "dataset")
    assert ds.meta.total_episodes == 3  # CueRecall: PickPlace has its own dataset
    on = SmolMemPolicy.from_pretrained(out / "train" / "smolmem" / "checkpoints" / "last" / "pretrained_model")
    off = SmolMemPolicy.from_pretrained(out / "train" / "memory_off" / "checkpoints" / "last" / "pretrained_model")
    assert on.config.use_memory and not off.config.use_memory and on.config.backbone == "nano"
    # PickPlace on pixels from the recording alone: what lerobot-record writes, then the arm's own kinematics
    from smolmem.perception import LayoutPerception

    recorded = LeRobotDataset("smolmem/demo_so101_pick_place", root=out / "dataset_pick_place")
    assert recorded.meta.total_episodes == 3 and "observation.environment_state" not in recorded.meta.features
    labelled = LeRobotDataset("smolmem/demo_so101_pick_place_kinematic", root=out / "dataset_pick_place_labelled")
    names = labelled.meta.features["observation.environment_state"]["names"]
    assert names and all(n.startswith("kinematic.") for n in names)  # no simulator state
    perception = LayoutPerception.load(out / "perception" / "model").config
    assert perception.task == "SO101PickPlace-v0" and perception.calibrated and perception.test_shift_px == 1
    assert perception.stem_pool == {"wrist": 4}  # the wrist stem at a quarter of its pixels (perception.tuned)
    seeing = SmolMemPolicy.from_pretrained(out / "seeing")  # the one checkpoint the evaluation ran
    assert seeing.config.use_environment_state and seeing.config.layout_perception and not seeing.config.use_memory
    assert seeing.config.environment_state_kind == "kinematic" and seeing.config.n_action_steps == 50
    assert seeing.config.environment_state_ignore == ["object.z"] and seeing.config.weight_average_decay == 0.995
    assert seeing.config.inference_noise_scale == 0.0  # each chunk from zero noise (pick_place_noise_scale.json)
    assert seeing.config.prefix_cache_every == 4  # trained on every 4th frame's encoded prefix
    assert json.loads((out / "eval" / "seeing" / "PickPlace" / "eval_info.json").read_text())["policy"] == str(
        out / "seeing")

    results = json.loads((out / "results.json").read_text())
    table = {}
    for line in (out / "report.md").read_text().splitlines():
        m = re.match(r"\| (\w+) \| (\w+) \| (\d+)/(\d+) \| ([\d.]+) \| ([\d.]+)–([\d.]+) \|", line)
        if m:
            table[(m[1], m[2])] = (int(m[3]), int(m[4]), float(m[5]), float(m[6]), float(m[7]))
    assert len(table) == 3 == len(results["rows"]) and ("PickPlace", "seeing") in table
    assert any(g["what"] == "PickPlace, seeing" for g in results["goals"])
    for r in results["rows"]:
        k, n, pc, lo, hi = table[(r["task"], r["variant"])]
        assert (k, n) == (r["successes"], r["n"]) and pc == round(r["pc_success"], 1)
        assert (lo, hi) == (round(r["ci95"][0], 1), round(r["ci95"][1], 1))
        per_episode = json.loads((out / "eval" / r["variant"] / r["task"] / "eval_info.json").read_text())["per_episode"]
        assert k == sum(e["success"] for e in per_episode)


def test_demo_reports_an_unwritable_output_before_any_work(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    proc = subprocess.run([str(BIN / "smolmem"), "demo", "--quick", "--output", str(blocker / "demo")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "cannot write to" in proc.stderr and "Traceback" not in proc.stderr


def test_demo_refuses_to_mix_settings_in_one_folder(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "demo_state.json").write_text(json.dumps({"plan": {"steps": 1}, "stages": {}}))
    proc = subprocess.run([str(BIN / "smolmem"), "demo", "--quick", "--output", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "other settings" in proc.stderr


def test_budget_scales_the_plans_time_model_not_a_run():
    """The plan's sizes and its time model, on a faked bf16 machine (the time model is constants measured on
    one: this checks the arithmetic, not a run)."""
    from cpu_reports import AMX_XEON

    from smolmem.demo.plan import plan_for
    from smolmem.errors import SmolMemError

    default, longer = plan_for(Path("x"), cpu=AMX_XEON), plan_for(Path("x"), budget_minutes=60, cpu=AMX_XEON)
    assert default.numeric_path == "bfloat16"
    assert longer.steps > default.steps and longer.eval_episodes >= default.eval_episodes
    assert longer.seeing_steps > default.seeing_steps and longer.perception_steps > default.perception_steps
    assert longer.seeing_episodes > default.seeing_episodes
    for minutes in (15, 40):
        plan = plan_for(Path("x"), budget_minutes=minutes, cpu=AMX_XEON)
        assert abs(sum(plan.estimate_s().values()) - minutes * 60) <= 60
    # PickPlace on pixels by default; --no-seeing learns it from the images beside CueRecall instead
    images = plan_for(Path("x"), seeing=False, cpu=AMX_XEON)
    assert default.runs() == [("smolmem", "CueRecall"), ("memory_off", "CueRecall"), ("seeing", "PickPlace")]
    assert ("smolmem", "PickPlace") in images.runs() and ("seeing", "PickPlace") not in images.runs()
    assert images.record_task() == "CueRecall:3,PickPlace:1" and default.record_task() == "CueRecall:1"
    with pytest.raises(SmolMemError, match="too short"):
        plan_for(Path("x"), budget_minutes=2, cpu=AMX_XEON)


def test_the_default_plan_fits_25_minutes_on_a_bf16_machine():
    """Measured once whole on a bf16 machine (an AMD EPYC Zen 5: 24.9 min, demo_default_seeing_bf16_avx512.json)."""
    from cpu_reports import AMX_XEON

    from smolmem.demo.plan import plan_for

    assert sum(plan_for(Path("x"), cpu=AMX_XEON).estimate_s().values()) <= 25 * 60  # the limit


def test_plan_on_a_faked_avx2_machine_uses_its_fp32_time_model():
    from cpu_reports import AMX_XEON, ZEN3

    from smolmem.demo.plan import plan_for

    xeon, zen = plan_for(Path("x"), cpu=AMX_XEON), plan_for(Path("x"), cpu=ZEN3)
    assert zen.numeric_path == "float32" and "AVX2" in zen.seconds.machine
    est, ref = zen.estimate_s(), xeon.estimate_s()
    assert all(est[k] >= ref[k] for k in ref) and sum(est.values()) > sum(ref.values())
    # a budget is met with the time model of the machine the demo runs on
    for minutes in (25, 45):
        fitted = plan_for(Path("x"), budget_minutes=minutes, cpu=ZEN3)
        assert abs(sum(fitted.estimate_s().values()) - minutes * 60) <= 90
        assert fitted.steps < plan_for(Path("x"), budget_minutes=minutes, cpu=AMX_XEON).steps


def test_a_demo_resumes_on_a_machine_with_another_numeric_path(tmp_path):
    from cpu_reports import AMX_XEON, ZEN3

    from smolmem.demo.pipeline import Demo
    from smolmem.demo.plan import plan_for

    first = Demo(plan_for(tmp_path, cpu=AMX_XEON))
    first._mark("record", {"seconds": 1})
    again = Demo(plan_for(tmp_path, cpu=ZEN3))  # the same settings: no "other settings" refusal
    assert again.done("record")


def test_demo_steps_option_sets_the_plan_and_rejects_nonsense(tmp_path, capsys, monkeypatch):
    from smolmem.cli.main import main
    from smolmem.demo import pipeline

    seen = {}
    monkeypatch.setattr(pipeline.Demo, "run", lambda self: seen.setdefault("steps", self.plan.steps))
    assert main(["demo", "--steps", "1500", "--output", str(tmp_path / "a")]) == 0
    assert seen["steps"] == 1500
    assert main(["demo", "--steps", "0", "--output", str(tmp_path / "b")]) == 2
    assert "--steps must be at least 1" in capsys.readouterr().err


def test_a_failing_background_recording_says_what_failed_and_how_to_resume(tmp_path):
    """The PickPlace dataset records in a second process beside the CueRecall one: its failure must reach the
    user as one clear message, not a child's traceback."""
    from smolmem.demo.recording import BackgroundRecording
    from smolmem.errors import SmolMemError
    from smolmem.sim.record import RecordConfig

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    cfg = RecordConfig(repo_id="t/x", root=blocker / "dataset", task="PickPlace", episodes=1, environment_state="layout")
    recording = BackgroundRecording(cfg, "recording")
    with pytest.raises(SmolMemError, match=r"recording the PickPlace demonstrations .* failed .*cannot write.*re-run"):
        recording.wait()


def test_stage_records_name_their_evaluation_and_old_state_files_still_read(tmp_path):
    from smolmem.demo.layout import RunLayout, eval_of, eval_stage, train_stage
    from smolmem.demo.report import collect_results

    layout = RunLayout(tmp_path)
    assert layout.checkpoint("memory_off") == tmp_path / "train" / "memory_off" / "checkpoints" / "last" / \
        "pretrained_model"
    assert train_stage("world_model") == "world_model" and train_stage("smolmem") == "train_smolmem"
    summary = {"n": 10, "successes": 7, "pc_success": 70.0, "ci95": [40.0, 89.0], "seconds": 3.0}
    state = {"stages": {eval_stage("memory_off", "CueRecall"): {"variant": "memory_off", "task": "CueRecall",
                                                                **summary},
                        "eval_smolmem_wm_PickPlace": summary,  # written before records named it
                        "train_smolmem": {"seconds": 1.0, "steps": 5}}}
    assert eval_of("train_smolmem", {}) is None
    rows = {(r["variant"], r["task"]) for r in collect_results(tmp_path, state)["rows"]}
    assert rows == {("memory_off", "CueRecall"), ("smolmem_wm", "PickPlace")}

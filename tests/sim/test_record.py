"""Sim datasets: LeRobot v3 round trip, resume, interruption, clear errors, video and Rerun export."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from smolmem.cli.main import main as cli
from smolmem.sim.record import RecordConfig, record_dataset


def _sigint_as_in_a_terminal() -> None:
    """A CI shell may start us in the background with SIGINT ignored, which the child would inherit."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_dataset_round_trip_with_delta_timestamps(cue_dataset):
    ds = cue_dataset
    assert ds.meta.total_episodes == 2 and ds.fps == 30
    assert ds.meta.robot_type == "so101_twin"
    assert set(ds.meta.video_keys) == {"observation.images.top", "observation.images.wrist"}
    assert ds.meta.features["observation.state"]["names"][0] == "shoulder_pan.pos"
    again = LeRobotDataset(ds.repo_id, root=ds.root,
                           delta_timestamps={"action": [i / 30 for i in range(50)], "observation.images.top": [-1 / 30, 0]})
    item = again[10]
    assert item["action"].shape == (50, 6)
    assert item["observation.images.top"].shape == (2, 3, 64, 64)
    assert isinstance(item["task"], str) and "spot" in item["task"]
    # frames hold the expert's real trajectory: the arm is still during the hold, then moves
    ep = ds.meta.episodes[0]
    states = np.stack([ds.hf_dataset[i]["observation.state"].numpy() for i in range(ep["dataset_from_index"],
                                                                                       ep["dataset_to_index"])])
    assert np.ptp(states[:60], axis=0).max() < 0.5 and np.ptp(states[70:], axis=0).max() > 5


@pytest.mark.parametrize("commit_every", [1, 10])
def test_resume_continues_the_seed_sequence(tmp_path, commit_every):
    root = tmp_path / "ds"
    calls = []

    def stop_after_two(done, total, kept):
        calls.append(done)
        if done == 2:
            raise KeyboardInterrupt

    cfg = RecordConfig(repo_id="local/r", root=root, task="PickPlace", episodes=3, image_size=64, cameras=("top",),
                       commit_every=commit_every)
    with pytest.raises(KeyboardInterrupt):
        record_dataset(cfg, progress=stop_after_two)
    assert LeRobotDataset("local/r", root=root).meta.total_episodes == 2
    cfg.resume = True
    ds = record_dataset(cfg)
    assert ds.meta.total_episodes == 3
    fresh = record_dataset(RecordConfig(repo_id="local/f", root=tmp_path / "fresh", task="PickPlace", episodes=3,
                                        image_size=64, cameras=("top",)))
    a = ds.hf_dataset.with_format("numpy")["observation.state"]
    b = fresh.hf_dataset.with_format("numpy")["observation.state"]
    np.testing.assert_allclose(np.stack(a), np.stack(b), atol=1e-5)  # same data as an uninterrupted run


def _sigint_ignored_as_in_the_background() -> None:
    """What a shell does for `smolmem sim record ... &`: the command starts with SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["kill -INT", "kill"])
def test_a_stopped_recording_keeps_finished_episodes_even_when_started_in_the_background(tmp_path, stop):
    root = tmp_path / "ds"
    proc = subprocess.Popen([str(Path(sys.executable).parent / "smolmem"), "sim", "record", "--task", "CueRecall",
                             "--episodes", "30", "--repo-id", "local/c", "--root", str(root), "--image-size", "64"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=_sigint_ignored_as_in_the_background)
    first_video = Path("videos/observation.images.top/chunk-000/file-000.mp4")
    deadline = time.time() + 240
    while time.time() < deadline and not any((r / first_video).exists() for r in (root, tmp_path / "ds.partial")):
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(stop)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()[-2000:]
    assert "--resume" in err.decode()
    assert "[mp4 @" not in err.decode()  # FFmpeg's statistics stay off the console after the first video
    ds = LeRobotDataset("local/c", root=root)
    n = ds.meta.total_episodes
    assert 1 <= n < 30
    assert len(ds) == ds.meta.total_frames and ds[len(ds) - 1]["episode_index"].item() == n - 1
    assert not (tmp_path / "ds.partial").exists()


def test_existing_root_and_bad_input_get_one_line_errors(tmp_path, capsys, cue_dataset):
    assert cli(["sim", "record", "--repo-id", "local/cue", "--root", str(cue_dataset.root)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--resume" in err and "Traceback" not in err
    for argv, needle in [
        (["--task", "Juggle"], "unknown task"),
        (["--robot", "koch"], "unknown robot"),
        (["--cameras", "top,side"], "do not exist"),
        (["--num-spots", "1"], "at least 2 spots"),
        (["--cue-steps", "30", "--delay-steps", "10"], "shorter than the cue"),
        (["--root", "/proc/nope/ds"], "cannot write"),
        (["--resume", "--root", str(tmp_path / "none")], "holds no LeRobot dataset"),
    ]:
        assert cli(["sim", "record", "--repo-id", "local/x", *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "none").exists()


def test_export_video_and_rerun(cue_dataset, tmp_path):
    import av

    out = tmp_path / "ep0.mp4"
    assert cli(["sim", "export-video", "--repo-id", "local/cue", "--root", str(cue_dataset.root), "--out", str(out)]) == 0
    with av.open(str(out)) as c:
        frames = sum(1 for _ in c.decode(video=0))
        stream = c.streams.video[0]
        assert (stream.width, stream.height) == (128, 64)  # two 64 px cameras side by side
    assert frames == cue_dataset.meta.episodes[0]["length"]
    rrd = tmp_path / "ep0.rrd"
    assert cli(["sim", "view", "--repo-id", "local/cue", "--root", str(cue_dataset.root), "--save", str(rrd)]) == 0
    assert rrd.stat().st_size > 10_000


def test_record_state_is_written(cue_dataset):
    state = json.loads(Path(cue_dataset.root, "meta", "smolmem_record.json").read_text())
    assert state["task"] == "CueRecall" and state["next_seed_offset"] >= 2


def test_package_data_ships_in_the_wheel(tmp_path):
    """A wheel (not only an editable checkout) carries the MJCF the twins load."""
    import zipfile

    repo = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(repo)], check=True, env={**os.environ, "PIP_CONSTRAINT": ""})
    wheel = next(tmp_path.glob("smolmem-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "smolmem/_data/sim/so101.xml" in names and "smolmem/_data/sim/so100.xml" in names


def test_push_without_hub_access_is_a_clear_error_and_keeps_the_dataset(cue_dataset, monkeypatch):
    from smolmem.cli.sim import _push
    from smolmem.errors import SmolMemError

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(SmolMemError, match="could not push.*complete at"):
        _push(cue_dataset, private=False)
    assert LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root).meta.total_episodes == 2


def test_multi_task_dataset_takes_turns_and_resumes(tmp_path):
    from smolmem.sim.record import RecordConfig, record_dataset

    root = tmp_path / "multi"
    cfg = RecordConfig(repo_id="local/multi", root=root, task="CueRecall,PickPlace", episodes=2, image_size=64,
                       cameras=("top",))
    ds = record_dataset(cfg)
    tasks = [ds[ds.meta.episodes[i]["dataset_from_index"]]["task"] for i in range(2)]
    assert "spot" in tasks[0] and ("cube" in tasks[1] or "block" in tasks[1])  # CueRecall, then PickPlace
    cfg.episodes, cfg.resume = 3, True
    ds = record_dataset(cfg)
    assert ds.meta.total_episodes == 3 and "spot" in ds[ds.meta.episodes[2]["dataset_from_index"]]["task"]


def test_cue_cycled_layouts_cue_every_spot_once_and_weighted_turns_resume(tmp_path):
    import numpy as np

    from smolmem.sim.record import RecordConfig, record_dataset

    root = tmp_path / "cycled"
    cfg = RecordConfig(repo_id="local/cycled", root=root, task="CueRecall:3,PickPlace", episodes=2, image_size=64,
                       cameras=("top",), cue_cycle=True)
    assert cfg.turns == ["CueRecall", "CueRecall", "CueRecall", "PickPlace"] and cfg.tasks == ["CueRecall", "PickPlace"]
    record_dataset(cfg)
    cfg.episodes, cfg.resume = 4, True  # a resume continues the cycle (cue 2 of layout 0), then PickPlace
    ds = record_dataset(cfg)
    eps = [ds.meta.episodes[i] for i in range(4)]
    firsts = [ds[e["dataset_from_index"]] for e in eps]
    assert all("spot" in f["task"] for f in firsts[:3]) and ("cube" in firsts[3]["task"] or "block" in firsts[3]["task"])
    assert len({f["task"] for f in firsts[:3]}) == 1  # one layout: the same instruction draw
    lasts = [ds[e["dataset_to_index"] - 1]["action"].numpy() for e in eps[:3]]
    assert min(np.abs(a - b).max() for i, a in enumerate(lasts) for b in lasts[i + 1:]) > 5  # three different spots
    # after the cue the three episodes look the same; during it they do not
    img = [[ds[e["dataset_from_index"] + t]["observation.images.top"] for e in eps[:3]] for t in (2, 40)]
    assert float((img[1][0] - img[1][1]).abs().mean()) < 0.5 * float((img[0][0] - img[0][1]).abs().mean())


def test_a_bad_task_weight_is_a_clear_error(tmp_path):
    import pytest

    from smolmem.errors import SmolMemError
    from smolmem.sim.record import RecordConfig

    with pytest.raises(SmolMemError, match="positive whole number"):
        _ = RecordConfig(repo_id="local/x", root=tmp_path / "x", task="CueRecall:0").turns

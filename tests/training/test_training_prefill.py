"""Prefilling SmolMem's prefix cache before lerobot-train's first step: same losses, no video decoded after."""

from __future__ import annotations

import copy

import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors

from smolmem.errors import SmolMemError
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.training.prefill import (
    SHARED_CACHE_ENV,
    PrefixCachedDataset,
    prefill_for_training,
    prefill_prefix_cache,
    wants_prefill,
)


def _policy(meta, **kw):
    cfg = SmolMemConfig(backbone="tiny", chunk_size=10, n_action_steps=10, memory_group_size=3, memory_group_stride=2,
                        memory_dim=32, world_model_dim=32, world_model_layers=1, use_world_model=False,
                        cache_vision_features=True, freeze_connector=True, device="cpu", push_to_hub=False, **kw)
    torch.manual_seed(0)
    return make_policy(cfg, ds_meta=meta)


def _loss(policy, batch) -> torch.Tensor:
    torch.manual_seed(1)  # the same flow-matching noise and times for both policies
    policy.train()
    return policy.forward(batch, reduction="none")[0]


def test_prefilled_frames_give_the_losses_of_frames_decoded_by_the_data_loader(cue_dataset):
    meta = cue_dataset.meta
    lazy = _policy(meta)
    prefilled = copy.deepcopy(lazy)
    pre, _ = make_pre_post_processors(lazy.config, dataset_stats=meta.stats)
    dt = resolve_delta_timestamps(lazy.config, meta)
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root, delta_timestamps=dt)
    assert wants_prefill(prefilled, ds)

    done = []
    assert prefill_prefix_cache(prefilled, ds, pre, lambda n, total: done.append((n, total))) == ds.num_frames
    assert done[-1] == (ds.num_frames, ds.num_frames)

    ds.__class__ = PrefixCachedDataset
    picks = [1, 30, ds.num_frames - 1]
    plain = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root, delta_timestamps=dt)
    with_images = torch.utils.data.default_collate([plain[i] for i in picks])
    without = torch.utils.data.default_collate([ds[i] for i in picks])
    assert not any(k in without for k in meta.camera_keys)  # the data loader decoded no video
    assert all(k in with_images for k in meta.camera_keys)
    for k in without:
        if isinstance(without[k], torch.Tensor):
            assert torch.equal(without[k], with_images[k]), k

    # sequential decoding + the run's preprocessor encode what training would have encoded from its own batch
    expected = _loss(lazy, pre(with_images))
    got = _loss(prefilled, pre(without))
    assert torch.allclose(got, expected, atol=1e-5)
    assert len(lazy.prefix_cache) < ds.num_frames  # the lazy policy encoded only the frames it drew


def test_caching_every_other_frame_keeps_half_and_trains_on_the_frame_before(cue_dataset):
    meta = cue_dataset.meta
    every = _policy(meta, prefix_cache_every=2)
    pre, _ = make_pre_post_processors(every.config, dataset_stats=meta.stats)
    dt = resolve_delta_timestamps(every.config, meta)
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root, delta_timestamps=dt)
    lengths = [int(meta.episodes[i]["length"]) for i in range(meta.total_episodes)]
    assert prefill_prefix_cache(every, ds, pre) == sum((n + 1) // 2 for n in lengths) < ds.num_frames
    kept = {int(ds.hf_dataset[i]["frame_index"]) % 2 for i in every.prefix_cache.items}
    assert kept == {0}  # each episode's frames 0, 2, 4, ...
    ds.__class__ = PrefixCachedDataset
    odd = next(i for i in range(ds.num_frames) if int(ds.hf_dataset[i]["frame_index"]) == 7)
    sample = pre(torch.utils.data.default_collate([ds[odd]]))
    lagged = dict(sample, index=sample["index"] - 1, timestamp=sample["timestamp"] - 1 / meta.fps)
    # frame 7 reads frame 6's prefix (and its memory group the frames before), with frame 7's own actions
    torch.testing.assert_close(_loss(every, sample), _loss(every, lagged))
    with pytest.raises(SmolMemError, match="smolmem.training.prefill"):  # images present: prefixes not prefilled
        _loss(every, pre(torch.utils.data.default_collate([LeRobotDataset(
            cue_dataset.repo_id, root=cue_dataset.root, delta_timestamps=dt)[odd]])))


def test_a_prefix_cache_too_small_for_every_nth_frame_says_what_to_raise(cue_dataset):
    meta = cue_dataset.meta
    policy = _policy(meta, prefix_cache_every=2, max_cached_frames=3)
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root,
                        delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    with pytest.raises(SmolMemError, match="max_cached_frames=3"):
        wants_prefill(policy, ds)


def test_a_batch_without_images_for_a_frame_not_cached_says_what_to_do(cue_dataset):
    meta = cue_dataset.meta
    policy = _policy(meta)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root,
                        delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    ds.__class__ = PrefixCachedDataset
    batch = pre(torch.utils.data.default_collate([ds[5]]))
    with pytest.raises(SmolMemError, match="not in the prefix cache"):
        _loss(policy, batch)


def test_runs_that_do_not_cache_the_whole_prefix_are_left_to_plain_lerobot_train(cue_dataset):
    meta = cue_dataset.meta
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root)
    assert not wants_prefill(_policy(meta, max_cached_frames=ds.num_frames - 1), ds)
    cfg = SmolMemConfig(backbone="tiny", chunk_size=10, n_action_steps=10, memory_dim=32, world_model_dim=32,
                        world_model_layers=1, use_world_model=False, cache_vision_features=True, device="cpu",
                        push_to_hub=False)
    assert not wants_prefill(make_policy(cfg, ds_meta=meta), ds)  # connector trained: its prefix changes


def test_runs_with_the_same_frozen_parts_share_the_saved_prefixes_and_others_encode_their_own(
        cue_dataset, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv(SHARED_CACHE_ENV, str(tmp_path))
    meta = cue_dataset.meta

    def run(policy):
        pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
        ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root,
                            delta_timestamps=resolve_delta_timestamps(policy.config, meta))
        caplog.clear()
        with caplog.at_level("INFO", logger="smolmem.training.prefill"):
            prefill_for_training(policy, ds, pre)
        assert type(ds) is PrefixCachedDataset and len(policy.prefix_cache) == ds.num_frames
        return caplog.text

    first = _policy(meta)
    assert "saved the prefixes" in run(first)
    (saved,) = tmp_path.glob("prefix-*.safetensors")

    # memory off is built with the same seed: the same frozen backbone and state projection
    memory_off = _policy(meta, use_memory=False)
    monkeypatch.setattr(memory_off.model, "encode", lambda *a, **k: pytest.fail("encoded a frame it could read"))
    assert "read" in run(memory_off)
    for key in (0, 17, meta.total_frames - 1):
        a, b = first.prefix_cache.items[key], memory_off.prefix_cache.items[key]
        assert torch.equal(a[0][0][0], b[0][0][0]) and torch.equal(a[1], b[1]) and torch.equal(a[4], b[4])

    torch.manual_seed(5)  # other frozen weights: another fingerprint, its own file
    other = make_policy(copy.deepcopy(first.config), ds_meta=meta)
    assert "saved the prefixes" in run(other)
    assert len(list(tmp_path.glob("prefix-*.safetensors"))) == 2

    saved.write_bytes(saved.read_bytes()[:1000])  # a truncated file (a full disk, a killed run) is not trusted
    log = run(_policy(meta))
    assert "cannot read the prefix cache" in log and "saved the prefixes" in log


def test_a_video_shorter_than_its_episode_is_named_not_a_decoder_traceback(cue_dataset, tmp_path):
    """As left by a recorder that dropped frames: the last episode's video ends before its last frames."""
    import shutil

    import pandas as pd

    root = tmp_path / "short"
    shutil.copytree(cue_dataset.root, root)
    key = cue_dataset.meta.video_keys[0]
    (episodes,) = (root / "meta" / "episodes").rglob("*.parquet")
    df = pd.read_parquet(episodes)
    df.loc[df.index[-1], f"videos/{key}/from_timestamp"] += 0.5  # its frames now reach past the file's end
    df.to_parquet(episodes)
    policy = _policy(cue_dataset.meta)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=cue_dataset.meta.stats)
    ds = LeRobotDataset(cue_dataset.repo_id, root=root)
    with pytest.raises(SmolMemError, match=f"episode {len(df) - 1}: cannot decode .*record the episodes again"):
        prefill_prefix_cache(policy, ds, pre)


def test_metric_lines_carry_exact_steps_past_a_thousand(monkeypatch):
    """The progress bar and the loss curve read lerobot-train's metric lines: 1250 must not read as 1000."""
    from lerobot.utils import logging_utils
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    from smolmem.training.lerobot_runs import parse_loss_line
    from smolmem.training.prefill import exact_metric_lines

    monkeypatch.setattr(logging_utils, "format_big_number", logging_utils.format_big_number)  # restored after
    tracker = MetricsTracker(8, 1000, 10, {"loss": AverageMeter("loss", ":.3f")}, initial_step=1249)
    tracker.loss = 0.25
    tracker.step()
    assert parse_loss_line(str(tracker)) == (1000, 0.25)  # lerobot's own "step:1K"
    exact_metric_lines()
    assert parse_loss_line(str(tracker)) == (1250, 0.25)


def test_freed_memory_is_kept_where_glibc_allows_it():
    import platform

    from smolmem.numerics.allocator import keep_freed_memory

    assert keep_freed_memory() is (platform.system() == "Linux" and platform.libc_ver()[0] == "glibc")
    assert keep_freed_memory() is keep_freed_memory()  # once, then a no-op


def test_the_training_child_reports_steps_and_losses_as_structured_lines(tmp_path, capsys, monkeypatch):
    """lerobot-train's metric records become progress lines when the parent reads them back, not LeRobot's text;
    none on a person's console."""
    import logging

    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    from smolmem.training.lerobot_runs import read_loss_curve
    from smolmem.training.progress import LINES_ENV, PREFIX, MetricsProgress, report

    report(prefill_done=1, prefill_total=9)  # to a person's console: nothing
    assert capsys.readouterr().out == ""
    monkeypatch.setenv(LINES_ENV, "1")  # a parent that reads the log back
    tracker = MetricsTracker(8, 1000, 10, {"loss": AverageMeter("loss", ":.3f")}, initial_step=1249)
    tracker.loss = 0.25
    tracker.step()
    log = logging.getLogger("lerobot-train-like")
    log.addHandler(MetricsProgress())
    log.propagate = False
    log.warning(tracker)
    log.warning("not a metric record")
    report(prefill_done=3, prefill_total=9)
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f'{PREFIX}{{"step": 1250, "loss": 0.25}}', f'{PREFIX}{{"prefill_done": 3, "prefill_total": 9}}']
    file = tmp_path / "run.log"
    file.write_text("INFO step:1K smpl:8K loss:0.900\n" + "\n".join(lines) + "\n")
    assert read_loss_curve(file) == [(1250, 0.25)]  # the structured line wins over LeRobot's rounded text
    (tmp_path / "old.log").write_text("INFO step:1K smpl:8K loss:0.900\n")
    assert read_loss_curve(tmp_path / "old.log") == [(1000, 0.9)]  # a log from before the progress lines

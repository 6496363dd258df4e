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
from smolmem.training.prefill import PrefixCachedDataset, prefill_prefix_cache, wants_prefill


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
    assert len(lazy._prefix_cache) < ds.num_frames  # the lazy policy encoded only the frames it drew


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

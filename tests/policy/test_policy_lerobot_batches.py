"""SmolMem on batches exactly as lerobot-train makes them: LeRobotDataset + delta timestamps + the preprocessor."""

import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors

from smolmem.policy.configuration_smolmem import SmolMemConfig


def test_memory_timesteps_and_frame_cache_survive_lerobots_preprocessor(cue_dataset, monkeypatch):
    """LeRobot's processors drop `frame_index`; the policy recovers it from `timestamp` and the dataset fps, so
    memory entries carry their true episode step and the frame cache is keyed by dataset index."""
    meta = cue_dataset.meta
    cfg = SmolMemConfig(backbone="tiny", chunk_size=10, n_action_steps=10, memory_group_size=3, memory_group_stride=2,
                        memory_dim=32, world_model_dim=32, world_model_layers=1, use_world_model=False,
                        cache_vision_features=True, device="cpu", push_to_hub=False)
    policy = make_policy(cfg, ds_meta=meta)
    assert policy.config.dataset_fps == meta.fps
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    ds = LeRobotDataset(cue_dataset.repo_id, root=cue_dataset.root,
                        delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    picks = [1, 30]  # frame 1: two group frames fall before the episode start; frame 30: none do
    raw = torch.utils.data.default_collate([ds[i] for i in picks])
    batch = pre(raw)
    assert "frame_index" not in batch  # why the policy cannot simply read it

    seen = []
    original = policy.model.memory_group
    monkeypatch.setattr(policy.model, "memory_group", lambda enc, times: (seen.extend(times.tolist()),
                                                                           original(enc, times))[1])
    policy.train()
    policy.forward(batch)
    frames = raw["frame_index"].tolist()
    expected = [[max(0, f + off) for f in frames] for off in policy.config.group_offsets]
    assert seen == expected
    # keys are dataset indices; frames before the episode start share the first frame's key
    first = int(raw["index"][0] - raw["frame_index"][0])
    assert set(policy.encoder.feature_cache.items) == {max(first, int(raw["index"][j]) + off)
                                                 for j in range(2) for off in policy.config.group_offsets}

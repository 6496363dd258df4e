"""The memory pathway works end to end: a cue seen only in an earlier frame decides the last frame's actions.

Frames of a group are flat grey except the oldest, which shows one of three colours; the chunk of the
last frame encodes that colour. With memory, the policy learns it; without memory the last frame alone
carries no information and it stays near chance.
"""

import pytest
import torch
from policy_batches import CAMS, lang, make_policy

from smolmem.policy.memory import BankState
from smolmem.policy.modeling_smolmem import select_frames

COLORS = torch.eye(3)


def cue_batch(cfg, b, gen, cue_visible_last=False):
    g, n = len(cfg.group_offsets), len(cfg.action_delta_indices)
    cls = torch.randint(0, 3, (b,), generator=gen)
    imgs = {k: 0.3 + 0.05 * torch.rand(b, g, 3, 64, 64, generator=gen) for k in CAMS}
    for i in range(b):
        imgs[CAMS[0]][i, 0, :, 16:48, 16:48] = COLORS[cls[i]][:, None, None]
    actions = torch.zeros(b, n, 6)
    start = cfg.group_offsets[-1] - cfg.group_offsets[0]
    actions[:, start:, :3] = COLORS[cls][:, None, :] * 2 - 1
    batch = {**imgs, "observation.state": torch.zeros(b, g, 6), "action": actions,
             "action_is_pad": torch.zeros(b, n, dtype=torch.bool), "frame_index": torch.full((b,), 50), **lang(b)}
    return batch, cls


def last_frames(policy, batch):
    """The same samples as the policy's own group sees them: its last `G` frames and their actions."""
    g = len(policy.config.group_offsets)
    n = len(policy.config.action_delta_indices)
    out = dict(batch)
    for k in (*CAMS, "observation.state"):
        out[k] = batch[k][:, -g:]
    out["action"], out["action_is_pad"] = batch["action"][:, -n:], batch["action_is_pad"][:, -n:]
    return out


def accuracy(policy, reference_cfg, b=30):
    batch, cls = cue_batch(reference_cfg, b, torch.Generator().manual_seed(99))
    batch = last_frames(policy, batch)
    policy.eval()
    with torch.no_grad():
        enc = policy.encoder.encode(policy.inputs(batch))
        g = len(policy.config.group_offsets)
        bank = BankState()
        for i, off in enumerate(policy.config.group_offsets):
            e = select_frames(enc, torch.arange(b) * g + i)
            extra, mask, bank = policy.model.memory_step(e, bank, torch.full((b,), 50.0 + off))
        torch.manual_seed(1)
        acts = policy.model.sample_actions(policy.model.context(e, extra, mask), b, 6, "cpu")
    return (acts[:, :, :3].mean(1).argmax(-1) == cls).float().mean().item()


def train(policy, reference_cfg, steps=150, b=12):
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=2e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        loss, _ = policy.forward(last_frames(policy, cue_batch(reference_cfg, b, gen)[0]))
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.slow
def test_memory_recalls_a_cue_from_an_earlier_frame_and_no_memory_cannot():
    with_memory = make_policy(use_world_model=False, memory_group_size=3, memory_group_stride=2)
    cfg = with_memory.config
    train(with_memory, cfg, steps=300)  # retrieval "clicks" after ~250 steps at this size
    assert accuracy(with_memory, cfg) >= 0.9
    # without memory a sample is its last frame alone (a group of 1), which never shows the cue
    without = make_policy(use_world_model=False, use_memory=False)
    train(without, cfg)
    assert accuracy(without, cfg) <= 0.6

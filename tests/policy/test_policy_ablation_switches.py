"""Every ablation switch the results report changes what the policy does on an episode where it should: the
same weights (where the switch keeps them), the same frames and noise, another chunk. An episode of 8 memory writes
against a capacity of 4, so consolidation has to choose. (At initialisation the timestep encoding moves a chunk by
only ~1e-6, so the test scales it up: it matters once trained.)"""

import pytest
import torch
from policy_batches import frame_batch, make_policy

SWITCHES = {  # setting: (base value, switched value[, other settings of both])
    "memory_consolidation": ("merge", "fifo"),
    "memory_fusion": ("gate", "add"),
    "timestep_encoding": (True, False),
    "memory_write_fused": (False, True),
    "perceptual_memory": (True, False),
    "cognitive_memory": (True, False),
    "use_memory": (True, False),
    "prefix_self_attn": (False, True),
    "use_world_model": (False, True),
    "keep_streams": (False, True, {"use_memory": False}),  # the memory-off control with its streams
}


def last_chunk(policy, frames=8):
    """The chunk at the last frame of an episode whose every frame is written to memory."""
    policy.eval().reset()
    for i in range(frames - 1):
        policy.observe(frame_batch(1, seed=i))
        policy._step += 1
    return policy.predict_action_chunk(frame_batch(1, seed=frames - 1), noise=torch.ones(1, 10, 6))


@pytest.mark.parametrize("name", list(SWITCHES))
def test_the_switch_changes_the_actions(name):
    base_value, switched_value, *other = SWITCHES[name]
    settings = {"use_world_model": False, "memory_capacity": 4, "observe_every": 1, **(other[0] if other else {})}
    base = make_policy(**{**settings, name: base_value})
    switched = make_policy(**{**settings, name: switched_value})
    shared = {k: v for k, v in base.state_dict().items() if k in switched.state_dict()
              and switched.state_dict()[k].shape == v.shape}
    switched.load_state_dict(shared, strict=False)
    with torch.no_grad():  # at initialisation the timestep encoding is faint beside the entries: make it count
        for n, p in base.named_parameters():
            if ".time_enc.mlp.2." in n:
                p.mul_(30.0)
    assert (last_chunk(base) - last_chunk(switched)).abs().max() > 1e-5, f"{name}={switched_value} changed nothing"

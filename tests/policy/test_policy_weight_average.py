"""--policy.weight_average_decay: LeRobot's own training step folds the weights into their average, and the
checkpoint deploys the average, not the last step's weights."""

import pytest
import torch
from accelerate import Accelerator
from lerobot.scripts.lerobot_train import update_policy
from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
from policy_batches import make_policy, train_batch
from safetensors.torch import load_file

from smolmem.policy.modeling_smolmem import SmolMemPolicy


def train_steps(policy, steps: int) -> None:
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    metrics = MetricsTracker(2, 100, 2, {"loss": AverageMeter("loss"), "grad_norm": AverageMeter("grdn"),
                                         "lr": AverageMeter("lr"), "update_s": AverageMeter("updt_s")})
    accelerator = Accelerator(cpu=True)
    torch.manual_seed(0)
    batch = train_batch(policy)
    for _ in range(steps):
        update_policy(metrics, policy, batch, optimizer, grad_clip_norm=10.0, accelerator=accelerator)


def test_checkpoint_keeps_the_average_of_lerobots_training_steps(tmp_path):
    policy = make_policy(weight_average_decay=0.9)
    start = {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}
    train_steps(policy, 30)
    average = policy.weight_average
    assert average is not None and average.updates == 30  # update_policy called policy.update() every step
    policy.save_pretrained(tmp_path / "ckpt")
    saved = load_file(tmp_path / "ckpt" / "model.safetensors")
    moved = [n for n in start if not torch.equal(start[n], dict(policy.named_parameters())[n].detach())]
    assert moved, "training changed no weight"
    for name in moved:
        current = dict(policy.named_parameters())[name].detach()
        assert torch.allclose(saved[name], average.shadow[name]), name
        assert not torch.allclose(saved[name], current), f"{name}: saved the last step's weights, not the average"
    frozen = [n for n, p in policy.named_parameters() if not p.requires_grad and n in saved]
    assert all(torch.equal(saved[n], dict(policy.named_parameters())[n].detach()) for n in frozen)
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.weight_average is None  # inference keeps no second copy
    assert torch.equal(dict(loaded.named_parameters())[moved[0]], saved[moved[0]])


def test_off_by_default_and_a_bad_decay_is_refused():
    policy = make_policy()
    train_steps(policy, 2)
    assert policy.weight_average is None
    with pytest.raises(ValueError, match="weight_average_decay"):
        make_policy(weight_average_decay=1.0)

"""World model: shape, size, distillation learns a known future mapping, fusion gate starts near 0.5."""

import torch

from smolmem.policy.world_model import ImaginationFusion, LatentWorldModel, distillation_loss


def test_default_size_is_a_few_million_parameters():
    wm = LatentWorldModel(feature_dim=1280, num_tokens=128, action_dim=6, horizon=8)
    n = sum(p.numel() for p in wm.parameters())
    assert 2e6 < n < 6e6, n


def test_predicts_future_tokens_and_needs_actions_when_conditioned():
    wm = LatentWorldModel(feature_dim=32, num_tokens=8, dim=32, layers=1, heads=2, action_dim=6, horizon=4)
    out = wm(torch.randn(2, 8, 32), torch.randn(2, 10, 6))
    assert out.shape == (2, 8, 32)
    try:
        wm(torch.randn(2, 8, 32))
        raise AssertionError("expected an error without actions")
    except ValueError as err:
        assert "planned actions" in str(err)


def test_distillation_fits_a_fixed_future_mapping():
    torch.manual_seed(0)
    wm = LatentWorldModel(feature_dim=16, num_tokens=4, dim=32, layers=2, heads=2)
    mix = torch.randn(16, 16)
    opt = torch.optim.Adam(wm.parameters(), lr=3e-3)
    x = torch.randn(64, 4, 16)
    target = torch.tanh(x @ mix)  # "the frame k steps later" as a fixed function of the current one
    first = None
    for _ in range(150):
        loss = distillation_loss(wm(x), target)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first


def test_fusion_starts_as_an_even_blend():
    torch.manual_seed(0)
    fuse = ImaginationFusion(feature_dim=16, dim=8, heads=2)
    out = fuse(torch.randn(2, 5, 8), torch.randn(2, 4, 16))
    assert out.shape == (2, 5, 8) and (fuse.gate.last_gate - 0.5).abs().max() < 0.02


def test_seq_first_layers_compute_what_batch_first_layers_compute_and_keep_their_parameter_names():
    from torch import nn

    from smolmem.policy.world_model import run_seq_first

    torch.manual_seed(0)
    seq_first = nn.TransformerEncoderLayer(32, 4, 64, dropout=0.0, norm_first=True)
    batch_first = nn.TransformerEncoderLayer(32, 4, 64, dropout=0.0, norm_first=True, batch_first=True)
    batch_first.load_state_dict(seq_first.state_dict())  # checkpoints from either layout load into the other
    x, pad = torch.randn(3, 7, 32), torch.zeros(3, 7, dtype=torch.bool)
    pad[0, 5:] = True
    want = batch_first(x, src_key_padding_mask=pad)
    got = run_seq_first(seq_first, x, pad)
    assert got.shape == x.shape
    assert torch.allclose(got[~pad], want[~pad], atol=1e-5)

"""The spatial readout: keypoints that find what the instruction names, and a policy that keeps its other parts."""


import pytest
import torch
from policy_batches import frame_batch, make_config, make_policy, train_batch
from torch import Tensor

from smolmem.policy.backbone import TOKENS_PER_FRAME, PrefixEncoding
from smolmem.policy.readout import SpatialReadout, grid_coordinates

FEATURES, LANG_HEADS, HEAD_DIM = 16, 2, 8


def scene(b: int, gen: torch.Generator, side: int = 8) -> tuple[PrefixEncoding, Tensor, Tensor]:
    """One camera with two marked cells (features A and B) on noise, and a one-word instruction naming one of
    them; the target is the named cell's (x, y). With side 16 the cells are on the fine grid (and the 8x8
    tokens are noise)."""
    feats = 0.1 * torch.randn(b, 1, side * side, FEATURES, generator=gen)
    cells = torch.stack([torch.randperm(side * side, generator=gen)[:2] for _ in range(b)])  # (B, 2) distinct
    rows = torch.arange(b)
    feats[rows, 0, cells[:, 0], 0] = 3.0  # A
    feats[rows, 0, cells[:, 1], 1] = 3.0  # B
    named = torch.randint(0, 2, (b,), generator=gen)
    words = torch.eye(LANG_HEADS * HEAD_DIM)[named]  # "A" or "B"
    start = TOKENS_PER_FRAME + 1
    values = torch.zeros(b, LANG_HEADS, start + 2, HEAD_DIM)
    values[:, :, start] = words.view(b, LANG_HEADS, HEAD_DIM)
    mask = torch.ones(b, start + 2, dtype=torch.bool)
    mask[:, start + 1] = False  # a padded instruction position: ignored
    values[:, :, start + 1] = 100.0
    coarse = feats if side == 8 else 0.1 * torch.randn(b, 1, TOKENS_PER_FRAME, FEATURES, generator=gen)
    enc = PrefixEncoding([(torch.zeros_like(values), values)], mask, coarse, torch.ones(b, 1, dtype=torch.bool),
                         torch.zeros(b, 4), fine_features=feats if side != 8 else None)
    return enc, grid_coordinates(side)[cells[rows, named]], named


@pytest.mark.parametrize("side", [8, 16])
def test_keypoints_learn_to_find_the_named_one_of_two_marked_cells(side: int) -> None:
    torch.manual_seed(0)
    readout = SpatialReadout(FEATURES, LANG_HEADS * HEAD_DIM, out_dim=32, num_cameras=1, keypoints=2, width=32,
                             side=side, fine=side != 8)
    opt = torch.optim.Adam(readout.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        enc, target, _ = scene(64, gen, side)
        _, _, xy = readout(enc)
        loss = (xy[:, 0, 0] - target).pow(2).sum(-1).mean()  # keypoint 0 is asked for the named cell
        opt.zero_grad()
        loss.backward()
        opt.step()
    enc, target, named = scene(256, torch.Generator().manual_seed(1), side)
    with torch.no_grad():
        tokens, mask, xy = readout(enc)
    error = (xy[:, 0, 0] - target).norm(dim=-1)
    cell = 2 / (side - 1)  # the distance between neighbouring cell centres
    assert error.median() < cell / 4, error.median()
    assert (error < cell / 2).float().mean() > 0.9  # both words: the instruction decides which cell
    assert (error[named == 0] < cell / 2).float().mean() > 0.85 and (error[named == 1] < cell / 2).float().mean() > 0.85
    assert tokens.shape == (256, 2, 32) and mask.all()


def test_the_readout_is_an_addition_that_leaves_every_other_part_as_it_was(tmp_path) -> None:
    plain, with_keypoints = make_policy(), make_policy(spatial_keypoints=4)
    params = dict(with_keypoints.named_parameters())
    for name, p in plain.named_parameters():  # same seeded initialisation: prefix caches stay shared
        torch.testing.assert_close(params.pop(name), p)
    assert params and all(n.startswith("model.readout.") for n in params)
    # memory and world model off: the keypoints alone join the expert's context, in training and at inference
    policy = make_policy(spatial_keypoints=4, use_memory=False, use_world_model=False)
    loss, _ = policy.forward(train_batch(policy))
    loss.backward()
    assert policy.model.readout.cell_k.weight.grad.abs().sum() > 0
    policy.eval()
    batch, noise = frame_batch(1), torch.randn(1, 10, 6)
    first = policy.predict_action_chunk(batch, noise=noise)
    policy.save_pretrained(tmp_path / "kp")
    with torch.no_grad():
        policy.model.readout.slot.add_(1.0)
    policy.reset()
    assert (policy.predict_action_chunk(batch, noise=noise) - first).abs().max() > 1e-4
    loaded = type(policy).from_pretrained(tmp_path / "kp").eval()
    torch.testing.assert_close(loaded.predict_action_chunk(batch, noise=noise), first)


def test_a_negative_keypoint_count_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="spatial_keypoints must be 0"):
        make_config(spatial_keypoints=-1)


def test_the_stride_8_grid_is_encoded_cached_saved_and_read_by_the_keypoints(tmp_path) -> None:
    from smolmem.policy.frame_cache import load_prefix_items, pack_prefix, save_prefix_items, unpack_prefix

    policy = make_policy(spatial_keypoints=4, spatial_stride=8, use_memory=False, use_world_model=False,
                         cache_vision_features=True, freeze_connector=True)
    assert policy.model.readout.coords.shape == (256, 2)  # 16x16 cells
    batch = train_batch(policy)
    enc = policy.encoder.encode(policy.inputs(batch))
    assert enc.fine_features.shape[1:] == (2, 256, 16)  # two cameras, 16x16 cells of the tower's first stage
    items = pack_prefix(enc)
    save_prefix_items(dict(enumerate(items)), tmp_path / "p.safetensors", {"fingerprint": "x"})
    loaded, _ = load_prefix_items(tmp_path / "p.safetensors")
    torch.testing.assert_close(unpack_prefix([loaded[i] for i in range(len(items))], torch.float32).fine_features,
                               enc.fine_features.to(torch.bfloat16).float())
    # training reads the cached prefix (no images), the keypoints read the fine grid and get gradients
    batch["index"] = torch.tensor([10, 20])
    loss, _ = policy.forward(batch)
    assert len(policy.prefix_cache) > 0
    no_images = {k: v for k, v in batch.items() if not k.startswith("observation.images.")}
    loss, _ = policy.forward(no_images)
    loss.backward()
    assert policy.model.readout.cell_k.weight.grad.abs().sum() > 0
    assert policy.model.readout.cell_k.weight.shape[1] == 16  # the fine grid's channels, not the tokens' 32


def test_the_stride_8_grid_needs_keypoints_and_a_backbone_that_has_it() -> None:
    with pytest.raises(ValueError, match="spatial_keypoints too"):
        make_config(spatial_stride=8)
    with pytest.raises(ValueError, match="must be 16"):
        make_config(spatial_stride=4, spatial_keypoints=4)
    with pytest.raises(ValueError, match="backbone=nano"):
        make_policy(backbone="smolvlm2", spatial_stride=8, spatial_keypoints=4)

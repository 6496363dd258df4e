"""SmolMem policy on the tiny backbone: shapes, no future leak, memory decoupling, save/load, overfit, errors."""

import pytest
import torch
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS
from policy_batches import CAMS, frame_batch, lang, make_config, make_policy, train_batch

from smolmem.errors import SmolMemError
from smolmem.policy.modeling_smolmem import SmolMemPolicy


def test_training_and_inference_shapes():
    policy = make_policy()
    loss, info = policy.forward(train_batch(policy))
    assert loss.dim() == 0 and torch.isfinite(loss) and info["frames"] == 3
    policy.eval()
    chunk = policy.predict_action_chunk(frame_batch(2))
    assert chunk.shape == (2, 10, 6)
    policy.reset()
    assert policy.select_action(frame_batch(2)).shape == (2, 6)


def test_delta_indices_give_sorted_groups_of_one_episode():
    cfg = make_config(memory_group_size=4, memory_group_stride=5, chunk_size=10)
    assert cfg.observation_delta_indices == [-15, -10, -5, 0]
    assert cfg.action_delta_indices == list(range(-15, 10))
    assert make_config(use_memory=False).observation_delta_indices == [0]
    assert make_config(training_stage="world_model").observation_delta_indices == [0, 4]


def test_no_future_frame_reaches_an_earlier_step():
    """Perturbing the last frame of a group leaves every earlier frame's expert output unchanged."""
    policy = make_policy()
    x = torch.randn(2, 10, 6)
    t = torch.full((2,), 0.4)
    outputs = []

    def record(ctx, actions, pad):  # the expert runs once over all frames, frame-major rows
        frames = actions.shape[0] // 2
        out = policy.model.expert(x.repeat(frames, 1, 1), t.repeat(frames), ctx)
        outputs.append(out.view(frames, 2, 10, 6))
        return out.sum(dim=(1, 2)) * 0  # a per-sample loss of zero

    policy.model.flow_loss = record
    batch = train_batch(policy)
    policy.forward(batch)
    first = outputs.pop()
    for k in CAMS:
        batch[k][:, -1] = torch.rand_like(batch[k][:, -1])
    batch["observation.state"][:, -1] += 3.0
    policy.forward(batch)
    second = outputs.pop()
    assert first.shape[0] == len(policy.config.group_offsets) > 1
    for i in range(first.shape[0] - 1):
        torch.testing.assert_close(first[i], second[i])
    assert not torch.allclose(first[-1], second[-1])


def test_one_expert_pass_over_the_group_gives_each_frame_the_loss_of_a_frame_by_frame_pass():
    """The expert runs once over all B*G frames; each frame must get the context (prefix + its own bank read),
    chunk and padding that running the group frame by frame gives it."""
    policy = make_policy(use_world_model=True)
    x = torch.randn(1, 10, 6)
    t = torch.full((1,), 0.4)

    def deterministic_loss(ctx, actions, pad):  # no noise draws: the same inputs give the same loss
        v = policy.model.expert(x.expand(actions.shape[0], -1, -1), t.expand(actions.shape[0]), ctx)
        return ((v - actions) ** 2).mean(-1).masked_fill(pad, 0).sum(1)

    policy.model.flow_loss = deterministic_loss
    batch = train_batch(policy)
    batch["observation.state_is_pad"][1, 0] = True  # one frame before its episode start
    batch["action_is_pad"][0, -3:] = True
    per_sample, _ = policy.forward(batch, reduction="none")

    from smolmem.policy.memory import BankState
    from smolmem.policy.modeling_smolmem import select_frames

    cfg, model = policy.config, policy.model
    offsets, g = cfg.group_offsets, len(cfg.group_offsets)
    enc = policy.encoder.encode(policy.inputs(batch))
    bank, rows, expected = BankState(), torch.arange(2) * g, []
    for i, off in enumerate(offsets):
        enc_i = select_frames(enc, rows + i)
        extra, extra_mask, bank = model.memory_step(enc_i, bank, (batch["frame_index"].float() + off).clamp(min=0))
        start = off - offsets[0]
        pad = batch["action_is_pad"][:, start:start + 10] | batch["observation.state_is_pad"][:, i:i + 1]
        expected.append(deterministic_loss(model.context(enc_i, extra, extra_mask), batch["action"][:, start:start + 10],
                                           pad))
    valid = (~batch["observation.state_is_pad"]).float()
    torch.testing.assert_close(per_sample, (torch.stack(expected, 1) * valid).sum(1) / valid.sum(1))


def test_memory_changes_the_output_and_memory_off_does_not_remember():
    policy = make_policy(use_world_model=False).eval()
    noise = torch.randn(1, 10, 6)
    fresh = policy.predict_action_chunk(frame_batch(seed=5), noise=noise)
    policy.reset()
    for s in range(3):
        policy.observe(frame_batch(seed=s))
        policy._step += 1
    remembered = policy.predict_action_chunk(frame_batch(seed=5), noise=noise)
    assert not torch.allclose(fresh, remembered)
    off = make_policy(use_memory=False, use_world_model=False).eval()
    a = off.predict_action_chunk(frame_batch(seed=5), noise=noise)
    off.reset()
    for s in range(3):
        off.observe(frame_batch(seed=s))
        off._step += 1
    torch.testing.assert_close(a, off.predict_action_chunk(frame_batch(seed=5), noise=noise))


def test_observe_writes_memory_and_a_following_chunk_reuses_the_encoding(monkeypatch):
    policy = make_policy().eval()
    calls = []
    original = policy.model.encode
    monkeypatch.setattr(policy.model, "encode", lambda *a, **k: calls.append(1) or original(*a, **k))
    policy.observe(frame_batch())
    assert len(policy._bank) == 1 and len(calls) == 1
    policy.predict_action_chunk(frame_batch())
    assert len(calls) == 1 and len(policy._bank) == 1  # encoded and written once
    policy.reset()
    assert len(policy._bank) == 0 and policy._step == 0


def testselect_frames_action_observes_between_chunks():
    policy = make_policy(n_action_steps=5).eval()
    for i in range(7):
        policy.select_action(frame_batch(seed=i))
    assert len(policy._bank) == 4  # capacity 4: seven writes consolidated


def test_export_restore_memory(tmp_path):
    from safetensors.torch import load_file, save_file

    policy = make_policy().eval()
    for s in range(3):
        policy.select_action(frame_batch(seed=s))
    save_file(policy.export_memory(), tmp_path / "mem.safetensors")
    noise = torch.randn(1, 10, 6)
    a = policy.predict_action_chunk(frame_batch(seed=9), noise=noise)
    other = make_policy().eval()
    other.load_state_dict(policy.state_dict())
    other.restore_memory(load_file(tmp_path / "mem.safetensors"))
    torch.testing.assert_close(other.predict_action_chunk(frame_batch(seed=9), noise=noise), a)


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    policy = make_policy().eval()
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "ckpt")
    noise = torch.randn(1, 10, 6)
    torch.testing.assert_close(policy.predict_action_chunk(frame_batch(), noise=noise),
                               loaded.predict_action_chunk(frame_batch(), noise=noise))
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
    assert not list((tmp_path / "ckpt").glob("*.bin")) and not list((tmp_path / "ckpt").glob("*.pt"))


def test_seeded_inference_is_deterministic():
    policy = make_policy().eval()
    torch.manual_seed(3)
    a = policy.predict_action_chunk(frame_batch())
    policy.reset()
    torch.manual_seed(3)
    torch.testing.assert_close(a, policy.predict_action_chunk(frame_batch()))


def test_tiny_overfit_loss_falls():
    policy = make_policy(use_world_model=False)
    batch = train_batch(policy)
    params = policy.get_optim_params()
    opt = torch.optim.Adam(params, lr=3e-3)
    losses = []
    for _ in range(60):
        torch.manual_seed(0)  # the same flow-matching noise and time every step: a fit the model can reach
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]


def test_world_model_stage_trains_only_the_world_model_and_policy_stage_freezes_it(tmp_path):
    stage1 = make_policy(training_stage="world_model")
    names = {id(p) for p in stage1.model.world_model.parameters()}
    assert all(id(p) in names for p in stage1.get_optim_params())
    b = {k: torch.rand(2, 2, 3, 64, 64) for k in CAMS} | lang(2)
    loss, info = stage1.forward(b)
    assert "world_model_loss" in info and torch.isfinite(loss)
    stage1.save_pretrained(tmp_path / "wm")
    stage2 = make_policy(world_model_path=str(tmp_path / "wm"))
    torch.testing.assert_close(next(stage2.model.world_model.parameters()), next(stage1.model.world_model.parameters()))
    assert not any(p.requires_grad for p in stage2.model.world_model.parameters())
    assert all(".world_model." not in f".{n}" for n, p in stage2.named_parameters()
               if any(p is q for q in stage2.get_optim_params()))


def test_camera_errors_and_optional_camera_mask():
    policy = make_policy().eval()
    batch = frame_batch()
    del batch["observation.images.wrist"]
    with pytest.raises(SmolMemError, match="missing camera.*wrist.*rename_map.*optional_cameras"):
        policy.predict_action_chunk(batch)
    extra = frame_batch()
    extra["observation.images.front"] = extra.pop("observation.images.top")
    with pytest.raises(SmolMemError, match="unexpected camera.*front.*rename_map"):
        policy.predict_action_chunk(extra)
    masked = make_policy(optional_cameras=["wrist"]).eval()
    del extra["observation.images.front"], extra["observation.images.wrist"]
    with pytest.raises(SmolMemError, match="none of the policy's cameras.*rename_map"):
        masked.predict_action_chunk(extra)
    out = masked.predict_action_chunk(batch)
    assert out.shape == (1, 10, 6) and torch.isfinite(out).all()
    assert masked._observed[1].camera_mask.tolist() == [[True, False]]


def test_wrong_state_dimension_and_untokenized_batch():
    policy = make_policy().eval()
    batch = frame_batch()
    batch["observation.state"] = torch.randn(1, 7)
    with pytest.raises(SmolMemError, match="7 values.*expects 6"):
        policy.predict_action_chunk(batch)
    batch = frame_batch()
    del batch[OBS_LANGUAGE_TOKENS]
    with pytest.raises(SmolMemError, match="preprocessor"):
        policy.predict_action_chunk(batch)


def test_checkpoint_of_another_policy_type_is_a_clear_error(tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig

    cfg = ACTConfig(push_to_hub=False)
    cfg._save_pretrained(tmp_path)
    with pytest.raises(SmolMemError, match="'act' policy, not smolmem"):
        SmolMemPolicy.from_pretrained(tmp_path)
    # the one checkpoint reader: a missing folder gets the same message here as in `smolmem eval` and the server
    with pytest.raises(SmolMemError, match="cannot read a LeRobot policy checkpoint.*pretrained_model folder"):
        SmolMemPolicy.from_pretrained(tmp_path / "missing")


def test_long_instruction_is_truncated_with_a_warning(caplog):
    from smolmem.policy.tokenizer import SmolMemTokenizerStep

    step = SmolMemTokenizerStep(backbone="tiny", max_length=12)
    with caplog.at_level("WARNING"):
        out = step._tokenize_text(["pick up the red cube and put it in the blue bowl"])
    assert out["input_ids"].shape[1] == 12 and "truncated" in caplog.text


def test_bf16_inference_fast_path_tracks_fp32():
    policy = make_policy().eval()
    noise = torch.randn(1, 10, 6)
    ref = policy.predict_action_chunk(frame_batch(), noise=noise)
    policy.reset()
    policy.set_inference_dtype("bfloat16")
    assert policy.model.backbone.lm.embed_tokens.weight.dtype == torch.bfloat16
    out = policy.predict_action_chunk(frame_batch(), noise=noise)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert torch.corrcoef(torch.stack([ref.flatten(), out.flatten()]))[0, 1] > 0.95
    # memory ran under bf16 autocast, but the bank (exported per robot by a server) stays fp32
    assert len(policy._bank) == 1 and all(v.dtype == torch.float32 for v in policy._bank.entries.values())


def test_wrong_action_dimension_and_newer_checkpoint_format(tmp_path):
    import json

    policy = make_policy()
    batch = train_batch(policy)
    batch["action"] = batch["action"][..., :5]
    with pytest.raises(SmolMemError, match="5 values.*predicts 6"):
        policy.forward(batch)
    policy.save_pretrained(tmp_path / "ckpt")
    cfg = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    cfg["checkpoint_format"] = 99
    (tmp_path / "ckpt" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(SmolMemError, match="newer smolmem"):
        SmolMemPolicy.from_pretrained(tmp_path / "ckpt")


def test_stage2_checkpoint_loads_without_the_stage1_folder(tmp_path):
    import shutil

    make_policy(training_stage="world_model").save_pretrained(tmp_path / "wm")
    stage2 = make_policy(world_model_path=str(tmp_path / "wm"))
    stage2.save_pretrained(tmp_path / "policy")
    shutil.rmtree(tmp_path / "wm")  # e.g. the checkpoint was copied to another machine
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "policy")
    torch.testing.assert_close(next(loaded.model.world_model.parameters()), next(stage2.model.world_model.parameters()))


def test_vision_feature_cache_reuses_frames_and_keeps_the_loss(monkeypatch):
    policy = make_policy(cache_vision_features=True, use_world_model=False)
    batch = train_batch(policy)
    batch["index"] = torch.tensor([110, 220])
    calls = []
    original = policy.model.backbone.vision_features
    monkeypatch.setattr(policy.model.backbone, "vision_features", lambda x: calls.append(x.shape[0]) or original(x))
    torch.manual_seed(1)
    first, _ = policy.forward(batch)
    assert calls == [2 * 3 * 2] and len(policy.encoder.feature_cache) == 6  # 2 samples x 3 frames, 2 cameras each
    torch.manual_seed(1)
    second, _ = policy.forward(batch)
    assert calls == [12]  # all frames came from the cache
    torch.testing.assert_close(first, second, atol=2e-2, rtol=0)  # bf16 storage
    uncached = make_policy(use_world_model=False)
    uncached.load_state_dict(policy.state_dict())
    torch.manual_seed(1)
    torch.testing.assert_close(uncached.forward(batch)[0], first, atol=2e-2, rtol=0)


def test_inference_dtype_applies_at_inference_and_training_restores_fp32(tmp_path):
    make_policy(inference_dtype="bfloat16").save_pretrained(tmp_path / "ckpt")
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.model.expert.action_in.weight.dtype == torch.float32  # nothing cast until inference
    loaded.predict_action_chunk(frame_batch())
    assert loaded.model.expert.action_in.weight.dtype == torch.bfloat16
    assert loaded.model.per_memory.fusion.proj.weight.dtype == torch.float32
    loaded.train()
    assert loaded.model.expert.action_in.weight.dtype == torch.float32


def test_reduction_none_gives_one_loss_per_sample():
    policy = make_policy()
    batch = train_batch(policy)
    torch.manual_seed(0)
    per_sample, _ = policy.forward(batch, reduction="none")
    torch.manual_seed(0)
    mean, _ = policy.forward(batch)
    assert per_sample.shape == (2,)
    torch.testing.assert_close(per_sample.mean(), mean)


def test_frozen_connector_caches_whole_prefixes_and_keeps_the_loss(monkeypatch):
    policy = make_policy(cache_vision_features=True, freeze_connector=True, use_world_model=False)
    assert not any(p.requires_grad for p in policy.model.backbone.connector.parameters())
    assert not any(p.requires_grad for p in policy.model.state_proj.parameters())
    batch = train_batch(policy)
    batch["index"] = torch.tensor([110, 220])
    calls = []
    first_layer = policy.model.backbone.lm.layers[0]  # runs once per language-model pass
    original = first_layer.forward
    monkeypatch.setattr(first_layer, "forward", lambda *a, **k: calls.append(1) or original(*a, **k))
    torch.manual_seed(1)
    first, _ = policy.forward(batch)
    assert len(calls) == 1 and len(policy.prefix_cache) == 6  # 2 samples x 3 frames, one LM pass
    torch.manual_seed(1)
    second, _ = policy.forward(batch)
    assert len(calls) == 1  # the language model did not run again
    torch.testing.assert_close(first, second, atol=2e-2, rtol=0)  # bf16 storage
    second.backward()
    assert policy.model.expert.action_in.weight.grad is not None
    uncached = make_policy(freeze_connector=True, use_world_model=False)
    uncached.load_state_dict(policy.state_dict())
    torch.manual_seed(1)
    torch.testing.assert_close(uncached.forward(batch)[0], first, atol=2e-2, rtol=0)
    # a different instruction length in the batch: cached prefixes of other lengths are padded and masked
    other = {**batch, **lang(2, "touch it\n")}
    other["index"] = torch.tensor([110, 600])  # one cached (longer prefix), one new
    loss, _ = policy.forward(other)
    assert torch.isfinite(loss)


def test_frozen_world_model_tokens_are_cached_with_the_prefix_and_keep_the_loss(monkeypatch):
    policy = make_policy(cache_vision_features=True, freeze_connector=True, use_world_model=True)
    batch = train_batch(policy)
    batch["index"] = torch.tensor([110, 220])
    calls = []
    original = policy.model.world_model.forward
    monkeypatch.setattr(policy.model.world_model, "forward", lambda *a, **k: calls.append(1) or original(*a, **k))
    torch.manual_seed(1)
    first, _ = policy.forward(batch)
    assert len(calls) == 1  # one pass over the 6 new frames, none per memory step
    torch.manual_seed(1)
    second, _ = policy.forward(batch)
    assert len(calls) == 1  # cached: the world model did not run again
    torch.testing.assert_close(first, second, atol=2e-2, rtol=0)
    second.backward()
    assert policy.model.imagination.proj.weight.grad is not None  # the fusion still learns
    uncached = make_policy(freeze_connector=True, use_world_model=True)
    uncached.load_state_dict(policy.state_dict())
    torch.manual_seed(1)
    torch.testing.assert_close(uncached.forward(batch)[0], first, atol=2e-2, rtol=0)


def test_the_optimizer_preset_is_fused_adamw_and_steps_as_plain_adamw():
    policy = make_policy()
    fused = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    assert isinstance(fused, torch.optim.AdamW) and fused.defaults["fused"]
    params = list(policy.get_optim_params())
    copies = [p.detach().clone().requires_grad_() for p in params]
    kw = {k: fused.defaults[k] for k in ("lr", "betas", "eps", "weight_decay")}
    plain = torch.optim.AdamW(copies, **kw)
    for _ in range(3):
        for p, c in zip(params, copies, strict=True):
            p.grad = torch.randn_like(p)
            c.grad = p.grad.clone()
        fused.step()
        plain.step()
    for p, c in zip(params, copies, strict=True):
        torch.testing.assert_close(p, c)


def test_visual_tokens_know_their_grid_cell_and_older_checkpoints_load_as_saved(tmp_path):
    import json

    from smolmem.policy.backbone import TOKENS_PER_FRAME

    def prefix_tokens(policy):
        # every cell of both cameras shows the same features: only the grid position can tell tokens apart
        backbone = policy.model.backbone
        features = torch.ones(1, 2, TOKENS_PER_FRAME, backbone.feature_dim)
        enc = backbone.encode(None, torch.ones(1, 2, dtype=torch.bool), torch.zeros(1, backbone.hidden),
                              lang(1)[OBS_LANGUAGE_TOKENS], lang(1)[OBS_LANGUAGE_ATTENTION_MASK], features=features)
        return enc.layer_kv[0][1][0, :, :TOKENS_PER_FRAME]  # first layer's values of camera 1's cells

    values = prefix_tokens(make_policy(vision_positions=True))
    assert (values[:, 0] - values[:, 63]).abs().max() > 1e-3  # opposite corners differ
    flat = prefix_tokens(make_policy(vision_positions=False))
    torch.testing.assert_close(flat[:, 0], flat[:, 63])
    # a checkpoint written before either option existed (no such keys) loads as saved
    old = make_policy(vision_positions=False, prefix_self_attn=False)
    old.save_pretrained(tmp_path / "old")
    cfg = json.loads((tmp_path / "old" / "config.json").read_text())
    del cfg["vision_positions"], cfg["prefix_self_attn"]
    # a config that asks for parts the weights lack: a clear error, no part left at random
    (tmp_path / "old" / "config.json").write_text(json.dumps({**cfg, "vision_positions": True}))
    with pytest.raises(SmolMemError, match="do not match its SmolMem config: size mismatch for model.backbone.connector"):
        SmolMemPolicy.from_pretrained(tmp_path / "old")
    (tmp_path / "old" / "config.json").write_text(json.dumps({**cfg, "prefix_self_attn": True}))
    with pytest.raises(SmolMemError, match=r"missing \['model.expert.layers.0.prefix_k.weight'"):
        SmolMemPolicy.from_pretrained(tmp_path / "old")
    (tmp_path / "old" / "config.json").write_text(json.dumps(cfg))
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "old")
    assert loaded.config.vision_positions is False and loaded.config.prefix_self_attn is False
    torch.testing.assert_close(loaded.model.backbone.connector.weight, old.model.backbone.connector.weight)


def test_an_episodes_actions_depend_on_the_episode_alone_not_on_what_ran_before_it():
    """Inference noise is seeded by the episode's first observation: the same episode gives the same actions
    whatever drew from torch's generator before it (another worker's seeds, the policy's construction) and
    whichever batch it runs in; another first observation draws other noise."""
    from smolmem.policy.episode_noise import EpisodeNoise

    policy = make_policy(use_world_model=False).eval()
    frame = frame_batch(1)

    def episode(steps=12):  # three chunks of n_action_steps=5
        policy.reset()
        return torch.stack([policy.select_action(frame) for _ in range(steps)])

    torch.manual_seed(0)
    first = episode()
    torch.manual_seed(1)
    torch.randn(1000)
    assert torch.equal(first, episode())
    a, b = torch.randn(1, 6), torch.randn(1, 6)
    together = EpisodeNoise().sample([torch.cat([a, b])], (10, 6), "cpu")
    alone = EpisodeNoise().sample([a], (10, 6), "cpu")
    assert torch.equal(together[0], alone[0]) and not torch.allclose(together[0], together[1])
    given = torch.zeros(1, 10, 6)  # noise passed in is used as it is
    policy.reset()
    assert torch.equal(policy.predict_action_chunk(frame, noise=given), policy.predict_action_chunk(frame, noise=given))


def test_the_inference_noise_scale_moves_each_chunk_towards_the_one_from_zero_noise():
    """inference_noise_scale multiplies the episode's noise: 0 gives the chunk integrated from zero (the same for
    every episode noise), 1 the chunk as before, values between lie between; outside 0-1 it is refused."""
    frame = frame_batch(1)
    chunks = {}
    for scale in (0.0, 0.5, 1.0):
        policy = make_policy(use_world_model=False, inference_noise_scale=scale).eval()
        torch.manual_seed(0)
        chunks[scale] = policy.predict_action_chunk(frame)
    policy.reset()
    torch.testing.assert_close(chunks[0.0], policy.predict_action_chunk(frame, noise=torch.zeros(1, 10, 6)))
    assert torch.equal(chunks[1.0], make_policy(use_world_model=False).eval().predict_action_chunk(frame))
    assert (chunks[0.5] - chunks[0.0]).abs().mean() < (chunks[1.0] - chunks[0.0]).abs().mean()
    with pytest.raises(ValueError, match="inference_noise_scale"):
        make_config(inference_noise_scale=1.5).validate_features()

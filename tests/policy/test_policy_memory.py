"""PCMB: consolidation on known vectors, FIFO, timestep encoding on keys only, gate init, reset, export."""

import torch

from smolmem.policy.memory import BankState, GateFusion, MemoryStream, append_and_consolidate


def _write(state, vecs, t, capacity=3, mode="merge"):
    return append_and_consolidate(state, {"per": torch.tensor(vecs, dtype=torch.float32).view(1, 1, -1)},
                                  torch.tensor([t]), capacity, mode)


def test_merge_picks_most_similar_adjacent_pair_and_averages():
    s = BankState()
    s = _write(s, [1.0, 0.0], 0)
    s = _write(s, [0.0, 1.0], 1)
    s = _write(s, [0.1, 1.0], 2)   # nearly parallel to entry 1
    s = _write(s, [1.0, 0.05], 3)  # over capacity 3: merge (1, 2), not (2, 3) or (0, 1)
    e = s.entries["per"][0, :, 0]
    assert len(s) == 3
    torch.testing.assert_close(e[0], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(e[1], torch.tensor([0.05, 1.0]))
    torch.testing.assert_close(e[2], torch.tensor([1.0, 0.05]))
    assert s.times[0].tolist() == [0.0, 1.0, 3.0]  # the merged entry keeps the earlier timestep


def test_fifo_drops_the_oldest():
    s = BankState()
    for t in range(5):
        s = _write(s, [float(t), 1.0], t, capacity=3, mode="fifo")
    assert s.times[0].tolist() == [2.0, 3.0, 4.0]
    assert s.entries["per"][0, :, 0, 0].tolist() == [2.0, 3.0, 4.0]


def test_entries_are_detached_copies():
    x = torch.ones(1, 2, 4, requires_grad=True)
    s = append_and_consolidate(BankState(), {"per": x * 2}, torch.tensor([0]), 4)
    assert not s.entries["per"].requires_grad
    x.data.add_(1.0)
    assert s.entries["per"].max().item() == 2.0


def test_timestep_encoding_is_on_keys_only():
    torch.manual_seed(0)
    stream = MemoryStream(dim=8, heads=2)
    entries = torch.randn(1, 3, 2, 8)
    keys_a, values_a = stream.keys_values(entries, torch.tensor([[0.0, 1.0, 2.0]]))
    keys_b, values_b = stream.keys_values(entries, torch.tensor([[5.0, 9.0, 20.0]]))
    torch.testing.assert_close(values_a, values_b)
    torch.testing.assert_close(values_a, entries.reshape(1, 6, 8))
    assert not torch.allclose(keys_a, keys_b)
    # the query carries no encoding: the output changes with entry times only through the keys
    cur = torch.randn(1, 2, 8)
    out_a = stream(cur, entries, torch.tensor([[0.0, 1.0, 2.0]]))
    out_b = stream(cur, entries, torch.tensor([[5.0, 9.0, 20.0]]))
    assert not torch.allclose(out_a, out_b)
    no_enc = MemoryStream(dim=8, heads=2, timestep_encoding=False)
    k, v = no_enc.keys_values(entries, torch.tensor([[0.0, 1.0, 2.0]]))
    torch.testing.assert_close(k, v)


def test_gate_starts_near_half_and_add_mode_averages():
    torch.manual_seed(0)
    gate = GateFusion(16)
    cur, ret = torch.randn(2, 5, 16), torch.randn(2, 5, 16)
    out = gate(cur, ret)
    assert (gate.last_gate - 0.5).abs().max() < 0.02
    torch.testing.assert_close(out, 0.5 * (cur + ret), atol=0.05, rtol=0)
    torch.testing.assert_close(GateFusion(16, "add")(cur, ret), 0.5 * (cur + ret))


def test_empty_bank_passes_tokens_through_and_reset_empties():
    stream = MemoryStream(dim=8, heads=2)
    cur = torch.randn(1, 3, 8)
    torch.testing.assert_close(stream(cur, None, None), cur)
    assert len(BankState()) == 0


def test_export_restore_round_trip(tmp_path):
    from safetensors.torch import load_file, save_file

    s = BankState()
    for t in range(4):
        s = append_and_consolidate(s, {"per": torch.randn(2, 3, 8), "cog": torch.randn(2, 1, 8)},
                                   torch.tensor([t, t]), capacity=3)
    save_file(s.to_tensors(), tmp_path / "bank.safetensors")
    r = BankState.from_tensors(load_file(tmp_path / "bank.safetensors"))
    assert len(r) == 3 and set(r.entries) == {"per", "cog"}
    torch.testing.assert_close(r.entries["per"], s.entries["per"])
    torch.testing.assert_close(r.times, s.times)


def test_batched_merge_uses_each_episodes_own_pair():
    a = [[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]  # pair (1, 2) is identical
    b = [[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]  # pair (0, 1) is identical
    s = BankState()
    for t in range(3):
        x = torch.tensor([a[t], b[t]]).view(2, 1, 2)
        s = append_and_consolidate(s, {"per": x}, torch.tensor([t, t]), capacity=2)
    assert s.times.tolist() == [[0.0, 1.0], [0.0, 2.0]]


def _frame_by_frame(stream, frames, times, masks):
    """G frames read one at a time, each written to the bank after its read (the inference order)."""
    bank, out = BankState(), []
    for i in range(frames.shape[0]):
        out.append(stream(frames[i], bank.entries.get("per"), bank.times, bank.mask("per")))
        bank = append_and_consolidate(bank, {"per": frames[i].float()}, times[i], capacity=16,
                                      masks={"per": masks[i]})
    return torch.stack(out)


def test_a_group_read_at_once_equals_frame_by_frame_reads_in_outputs_and_gradients():
    torch.manual_seed(0)
    g, b, n, d = 4, 3, 6, 16
    seq, batched = MemoryStream(dim=d, heads=2), MemoryStream(dim=d, heads=2)
    batched.load_state_dict(seq.state_dict())
    frames = torch.randn(g, b, n, d)
    times = torch.tensor([0.0, 25.0, 50.0, 75.0])[:, None].expand(g, b)
    masks = torch.ones(g, b, n, dtype=torch.bool)
    masks[0, 1, 3:] = False  # episode 1's second camera is missing on its first frame
    masks[:2, 2] = False  # episode 2 has nothing valid in frames 0 and 1: frame 1 must pass through
    x_seq, x_bat = frames.clone().requires_grad_(), frames.clone().requires_grad_()
    want = _frame_by_frame(seq, x_seq, times, masks)
    got = batched.read_earlier_frames(x_bat, times, masks)
    torch.testing.assert_close(got, want)
    torch.testing.assert_close(got[:2, 2], frames[:2, 2])
    assert not torch.allclose(got[1:], frames[1:])  # frames with an earlier valid frame did read it
    (want ** 2).sum().backward()
    (got ** 2).sum().backward()
    torch.testing.assert_close(x_bat.grad, x_seq.grad)  # the bank is detached: gradients reach only the readers
    for (name, p_seq), p_bat in zip(seq.named_parameters(), batched.parameters(), strict=True):
        torch.testing.assert_close(p_bat.grad, p_seq.grad, msg=name)


def test_a_frame_read_at_once_sees_no_later_frame():
    torch.manual_seed(0)
    stream = MemoryStream(dim=8, heads=2)
    frames, times = torch.randn(4, 1, 2, 8), torch.arange(4.0)[:, None]
    changed = frames.clone()
    changed[2] += 5.0
    base, after = stream.read_earlier_frames(frames, times), stream.read_earlier_frames(changed, times)
    torch.testing.assert_close(after[:2], base[:2])  # frames 0 and 1 come before frame 2
    assert not torch.allclose(after[3], base[3])  # frame 3 remembers it


def test_the_memory_off_control_differs_from_the_memory_policy_by_the_bank_alone():
    """`keep_streams`: with memory (and world model) off, the perceptual and cognitive tokens still reach the
    expert, so the control has every parameter of the memory policy but its two memory streams, and its actions
    read them; without it the tokens are dropped too (what a plain memory-off run trains)."""
    from policy_batches import frame_batch, make_policy

    def names(policy):
        return {n for n, _ in policy.named_parameters()}

    on = make_policy(use_world_model=False)
    control = make_policy(use_world_model=False, use_memory=False, keep_streams=True)
    bare = make_policy(use_world_model=False, use_memory=False)
    memory = {n for n in names(on) if n.startswith(("model.per_memory.", "model.cog_memory."))}
    assert memory and names(on) - memory == names(control)
    assert {n for n in names(control) if n.startswith(("model.per_in.", "model.cog_in."))}
    assert not {n for n in names(bare) if n.startswith(("model.per_in.", "model.cog_in."))}
    control.eval()
    frame, noise = frame_batch(1), torch.randn(1, 10, 6)
    before = control.predict_action_chunk(frame, noise=noise)
    with torch.no_grad():
        control.model.per_in.weight.mul_(3.0)  # the perceptual tokens change what the expert reads
    control.reset()
    assert (control.predict_action_chunk(frame, noise=noise) - before).abs().max() > 1e-4

"""The control loop on its own (a scripted policy, an arm with no physics): when chunks are asked for, how
they combine, what the arm does while it waits."""

from __future__ import annotations

import numpy as np
import pytest
from serve_helpers import ScriptedPolicy, StillArm

from smolmem.errors import SmolMemError
from smolmem.serve.control import ActionQueue, ControlLoop, LoopConfig


def test_overlapping_chunks_combine_as_configured():
    q = ActionQueue("weighted_average")
    q.add(0, np.zeros((4, 2)), now=0)
    q.add(2, np.ones((4, 2)), now=2)
    assert q.remaining(2) == 4
    np.testing.assert_allclose(q.pop(2), [0.7, 0.7])  # 0.3 old + 0.7 new
    np.testing.assert_allclose(q.pop(4), [1.0, 1.0])  # only the new chunk has step 4
    assert q.pop(3) is None  # passed steps are gone
    latest = ActionQueue("latest_only")
    latest.add(0, np.zeros((4, 2)), now=0)
    latest.add(1, np.ones((4, 2)), now=3)  # steps 1 and 2 were executed meanwhile
    assert latest.remaining(3) == 2 and latest.pop(3)[0] == 1.0 and latest.pop(4)[0] == 1.0


def test_sync_asks_when_the_queue_is_empty_and_sends_memory_frames_between():
    policy = ScriptedPolicy(chunk=10, observe_every=4)
    result = ControlLoop(StillArm(), policy, LoopConfig(mode="sync", realtime=False, max_steps=30)).run_episode(0, 0)
    assert policy.acts == [0, 10, 20]
    assert policy.observes == [4, 8, 12, 16, 24, 28]
    assert result.empty_ticks == 0 and result.memory_frames == 6
    np.testing.assert_array_equal(np.array(result.actions)[:, 0], np.arange(30))


def test_async_asks_ahead_and_never_starves_when_the_policy_is_faster_than_the_queue():
    policy = ScriptedPolicy(chunk=10, latency_s=0.05)
    arm = StillArm()
    cfg = LoopConfig(mode="async", realtime=True, fps=30, chunk_threshold=0.5, skip_similar=False, max_steps=60)
    result = ControlLoop(arm, policy, cfg).run_episode(0, 0)
    assert result.empty_ticks == 0
    assert policy.acts[:4] == [0, 5, 10, 15]  # at half a chunk left
    # weighted_average of two ramps that agree is the ramp: the arm follows it step by step
    np.testing.assert_allclose(np.array(result.actions)[:, 0], np.arange(60), atol=1e-5)


def test_while_the_queue_is_empty_the_arm_holds_its_last_goal():
    policy = ScriptedPolicy(chunk=4, latency_s=0.3)
    cfg = LoopConfig(mode="async", realtime=True, fps=30, skip_similar=False, max_steps=40)
    result = ControlLoop(StillArm(), policy, cfg).run_episode(0, 0)
    actions = np.array(result.actions)
    assert result.empty_ticks > 10
    starved = [k for k in range(1, len(actions)) if np.all(actions[k] == actions[k - 1])]
    assert len(starved) >= result.empty_ticks - 1


def test_a_chunk_slower_than_the_queue_still_moves_the_arm_on():
    """Chunks that take longer than a chunk lasts (a full-size policy on a 2-core CPU): the queue counts executed
    actions, so a chunk asked for while the arm stood still is executed from its first action, not dropped as
    stale; the arm keeps making progress between waits instead of stopping after the first chunk."""
    policy = ScriptedPolicy(chunk=10, latency_s=0.5)  # 15 ticks at 30 fps for a 10-action chunk
    cfg = LoopConfig(mode="async", realtime=True, fps=30, skip_similar=False, max_steps=90)
    result = ControlLoop(StillArm(), policy, cfg).run_episode(0, 0)
    moved = 90 - result.empty_ticks
    assert moved >= 30, (moved, result.chunks)  # dropping every late chunk as stale would leave 10
    # once chunks are known to be slower than the queue, the next one is asked for when the queue is empty
    assert all(b - a >= 20 for a, b in zip(policy.acts[2:], policy.acts[3:], strict=False)), policy.acts
    ramp = np.array(result.actions)[:, 0]
    assert np.all(np.diff(ramp) >= -1e-6)  # each chunk takes over from where the arm stood: it never goes back


def test_a_still_scene_is_not_sent_again_until_the_queue_needs_it():
    class Constant(ScriptedPolicy):
        def act(self, frame, step, **kw):
            reply = super().act(frame, step, **kw)
            reply.actions[:] = 0.0  # the arm never moves: every frame looks the same
            return reply

    policy = Constant(chunk=10, latency_s=0.02)
    cfg = LoopConfig(mode="async", realtime=True, fps=30, max_steps=60)
    result = ControlLoop(StillArm(), policy, cfg).run_episode(0, 0)
    assert result.skipped_similar > 0 and len(policy.acts) < 12 and result.empty_ticks == 0


def test_bad_loop_settings_are_refused_by_name():
    with pytest.raises(SmolMemError, match="--mode"):
        LoopConfig(mode="fast")
    with pytest.raises(SmolMemError, match="--aggregate"):
        LoopConfig(aggregate="median")
    with pytest.raises(SmolMemError, match="--chunk-threshold"):
        LoopConfig(chunk_threshold=1.5)
    with pytest.raises(SmolMemError, match="predicts 7 actions"):
        policy = ScriptedPolicy()
        policy.spec = type(policy.spec)(**{**policy.spec.__dict__, "action_dim": 7})
        ControlLoop(StillArm(), policy, LoopConfig())

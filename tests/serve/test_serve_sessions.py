"""One policy, many robots: each session's memory is its own, retries are answered as the first try, idle
sessions go away."""

from __future__ import annotations

import time

import numpy as np
import pytest
from serve_helpers import frame_of

from smolmem.serve.engine import ObservationError
from smolmem.serve.sessions import Session, SessionNotFound, SessionStore, TooManySessions


def _episode_frames(twin, steps: int) -> list[dict]:
    """Frames of a twin episode driven by a fixed open-loop action sequence (independent of the policy)."""
    frames = []
    for k in range(steps):
        frames.append(frame_of(twin))
        goal = frames[-1]["observation.state"] + np.float32(np.sin(k / 3.0) * 2.0)
        twin.send_action(dict(zip(twin.action_features, (float(v) for v in goal), strict=True)))
    return frames


def _run(engine, session, frames, seed, observe_every=4, chunk_every=10):
    """Chunks at multiples of chunk_every, memory frames at multiples of observe_every in between."""
    chunks = {}
    for step, frame in enumerate(frames):
        if step % chunk_every == 0:
            chunks[step] = engine.act(session, frame, step, episode_start=step == 0, seed=seed).actions
        elif step % observe_every == 0:
            engine.observe(session, frame, step, seed=seed)
    return chunks


def test_sessions_do_not_see_each_others_memory(engine, make_twin):
    a_frames, b_frames = _episode_frames(make_twin(3), 30), _episode_frames(make_twin(4), 30)
    alone_a = _run(engine, Session("a"), a_frames, seed=3)
    alone_b = _run(engine, Session("b"), b_frames, seed=4)
    # the same frames, interleaved request by request on one policy
    sa, sb = Session("a2"), Session("b2")
    mixed_a, mixed_b = {}, {}
    for step in range(30):
        for session, frames, out, seed in ((sa, a_frames, mixed_a, 3), (sb, b_frames, mixed_b, 4)):
            if step % 10 == 0:
                out[step] = engine.act(session, frames[step], step, episode_start=step == 0, seed=seed).actions
            elif step % 4 == 0:
                engine.observe(session, frames[step], step, seed=seed)
    for step in alone_a:
        np.testing.assert_array_equal(alone_a[step], mixed_a[step])
        np.testing.assert_array_equal(alone_b[step], mixed_b[step])
    assert not np.array_equal(alone_a[20], alone_b[20])
    # and the memory is read: the same frame after a different history gives a different chunk
    fresh = engine.act(Session("c"), a_frames[20], 20, episode_start=True, seed=3).actions
    assert not np.allclose(fresh, alone_a[20])


def test_a_retried_request_is_answered_from_the_same_memory(engine, make_twin):
    frames = _episode_frames(make_twin(5), 12)
    s = Session("r")
    _run(engine, s, frames[:11], seed=5)
    first = engine.act(s, frames[11], 11, seed=5)
    entries = first.memory_entries
    again = engine.act(s, frames[11], 11, seed=5)  # the reply was lost; the robot asks again
    np.testing.assert_array_equal(first.actions, again.actions)
    assert again.memory_entries == entries  # the frame was not written twice
    with pytest.raises(ObservationError, match="episode_start"):
        engine.act(s, frames[3], 3, seed=5)
    restart = engine.act(s, frames[0], 0, episode_start=True, seed=5)
    assert restart.memory_entries == 1


def test_a_frame_that_does_not_fit_the_policy_is_refused_by_name(engine, make_twin):
    frame = frame_of(make_twin(0))
    s = Session("bad")
    wrong_name = {("observation.images.front" if k.endswith("top") else k): v for k, v in frame.items()}
    with pytest.raises(ObservationError, match=r"missing \['observation.images.top'\].*unexpected "
                                               r"\['observation.images.front'\].*--rename-map"):
        engine.act(s, wrong_name, 0, episode_start=True)
    small = dict(frame, **{"observation.images.top": frame["observation.images.top"][:32, :32]})
    with pytest.raises(ObservationError, match=r"shape \(32, 32, 3\), the policy takes \(64, 64, 3\)"):
        engine.act(s, small, 0, episode_start=True)
    nan = dict(frame, **{"observation.state": np.full(6, np.nan, np.float32)})
    with pytest.raises(ObservationError, match="NaN"):
        engine.act(s, nan, 0, episode_start=True)
    assert engine.act(s, frame, 0, episode_start=True).actions.shape == (10, 6)


def test_sessions_resume_expire_and_are_bounded():
    store = SessionStore(timeout_s=0.2, max_sessions=2)
    a, resumed = store.open("", "so101_twin", "t")
    assert not resumed
    again, resumed = store.open(a.id)
    assert resumed and again is a
    store.open()
    with pytest.raises(TooManySessions, match="max-sessions"):
        store.open()
    time.sleep(0.3)
    assert len(store.expire()) == 2 and len(store) == 0
    with pytest.raises(SessionNotFound, match="open a new one"):
        store.get(a.id)
    b, resumed = store.open(a.id)  # an expired id gets a new session, and says so
    assert not resumed and b.id != a.id

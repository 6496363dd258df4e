"""A real server on loopback with real clients: the twin through the socket does what it does in-process,
sessions survive reconnects and not restarts, and nothing a client sends can hurt another."""

from __future__ import annotations

import random
import threading
import time

import grpc
import numpy as np
import pytest
from serve_helpers import frame_of

from smolmem.errors import SmolMemError
from smolmem.serve import wire_pb2 as wire
from smolmem.serve.control import ControlLoop, LoopConfig
from smolmem.serve.link import LocalPolicy, RemotePolicy
from smolmem.serve.server import SERVICE, PolicyServer

SYNC = LoopConfig(mode="sync", realtime=False, aggregate="latest_only", skip_similar=False)


def _episode(make_twin, policy, seed, config=SYNC):
    twin = make_twin(seed)
    return ControlLoop(twin, policy, config, task=twin.task_instruction).run_episode(0, seed)


def test_the_twin_through_the_server_matches_in_process_inference(engine, server, make_twin):
    for seed in (11, 12):
        here = _episode(make_twin, LocalPolicy(engine, "so101_twin"), seed)
        remote = RemotePolicy(server.address, robot_type="so101_twin")
        there = _episode(make_twin, remote, seed)
        remote.close()
        assert there.steps == here.steps > 100 and there.success == here.success
        assert there.memory_frames == here.memory_frames > 0
        np.testing.assert_array_equal(np.array(there.actions), np.array(here.actions))


def test_four_robots_at_once_each_get_their_own_episode(engine, server, make_twin):
    seeds = [21, 22, 23, 24]
    alone = {s: _episode(make_twin, LocalPolicy(engine, "so101_twin"), s).actions for s in seeds}
    together, errors = {}, []

    def drive(seed):
        from smolmem.lerobot_plugins.twin_robot import SO101Twin, SO101TwinConfig

        twin = SO101Twin(SO101TwinConfig(task="CueRecall", image_size=64, seed=seed))
        twin.connect()  # in its own thread: a twin's renderer belongs to the thread that made it
        try:
            policy = RemotePolicy(server.address, robot_type="so101_twin")
            loop = ControlLoop(twin, policy, SYNC, task=twin.task_instruction)
            together[seed] = loop.run_episode(0, seed).actions
            policy.close()
        except Exception as exc:  # reported below
            errors.append(exc)
        finally:
            twin.disconnect()

    threads = [threading.Thread(target=drive, args=(s,), daemon=True) for s in seeds]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not [t for t in threads if t.is_alive()], "a robot's episode did not end within 300 s"
    assert not errors, errors
    for s in seeds:
        np.testing.assert_array_equal(np.array(together[s]), np.array(alone[s]))


def test_a_memory_session_survives_a_reconnect(engine, server, make_twin):
    twin = make_twin(31)
    frames = []
    for _ in range(11):
        frames.append(frame_of(twin))
        twin.send_action(dict(zip(twin.action_features, map(float, frames[-1]["observation.state"] + 1), strict=True)))
    ref = LocalPolicy(engine)
    ref.act(frames[0], 0, episode_start=True, seed=31)
    ref.observe(frames[4], 4)
    ref.observe(frames[8], 8)
    expected = ref.act(frames[10], 10)

    first = RemotePolicy(server.address)
    first.act(frames[0], 0, episode_start=True, seed=31)
    first.observe(frames[4], 4)
    first.observe(frames[8], 8)
    first._channel.close()  # the robot's process dies without closing its session
    second = RemotePolicy(server.address, session_id=first.session_id)
    assert second.resumed
    got = second.act(frames[10], 10)
    assert got.memory_entries == expected.memory_entries == 4 and not got.extra["session_reset"]
    np.testing.assert_array_equal(got.actions, expected.actions)
    second.close()


def test_an_idle_session_expires_and_the_client_starts_afresh(engine, make_twin):
    frame = frame_of(make_twin(0))
    with PolicyServer(engine, port=0, session_timeout_s=0.3) as srv:
        client = RemotePolicy(srv.address)
        client.act(frame, 0, episode_start=True)
        assert client.session_id in srv.sessions
        time.sleep(1.0)
        assert client.session_id not in srv.sessions
        reply = client.act(frame, 10)
        assert reply.extra["session_reset"] and client.session_resets == 1 and reply.memory_entries == 1


def test_a_token_is_required_when_set_and_off_loopback(engine, make_twin):
    frame = frame_of(make_twin(0))
    with pytest.raises(SmolMemError, match="token-file"):
        PolicyServer(engine, host="0.0.0.0", port=0)
    with PolicyServer(engine, port=0, token="s3cret-token-0123456789") as srv:
        for token in (None, "wrong-token-0123456789"):
            with pytest.raises(SmolMemError, match="UNAUTHENTICATED.*token"):
                RemotePolicy(srv.address, token=token)
        ok = RemotePolicy(srv.address, token="s3cret-token-0123456789")
        assert ok.act(frame, 0, episode_start=True).actions.shape == (10, 6)


def test_a_client_that_gives_up_mid_chunk_can_ask_again(engine, server, make_twin):
    frame = frame_of(make_twin(0))
    expected = LocalPolicy(engine).act(frame, 0, episode_start=True, seed=9).actions
    client = RemotePolicy(server.address, reconnect_s=0.5)
    client.timeout_s = 1e-4  # the reply never reaches the robot
    with pytest.raises(SmolMemError, match="has not answered step 0"):
        client.act(frame, 0, episode_start=True, seed=9)
    client.timeout_s = 10.0
    again = client.act(frame, 0, episode_start=True, seed=9)
    np.testing.assert_array_equal(again.actions, expected)


def _raw_call(channel, method: str):
    return channel.unary_unary(f"/{SERVICE}/{method}")  # bytes in, bytes out


def test_a_thousand_bad_requests_are_refused_while_another_robot_keeps_its_rate(engine, server, make_twin):
    seed = 41
    reference = _episode(make_twin, LocalPolicy(engine, "so101_twin"), seed).actions
    good: dict = {}

    def drive():
        from smolmem.lerobot_plugins.twin_robot import SO101Twin, SO101TwinConfig

        twin = SO101Twin(SO101TwinConfig(task="CueRecall", image_size=64, seed=seed))
        twin.connect()
        policy = RemotePolicy(server.address, robot_type="so101_twin")
        good["result"] = ControlLoop(twin, policy, SYNC, task=twin.task_instruction).run_episode(0, seed)
        policy.close()
        twin.disconnect()

    robot = threading.Thread(target=drive)
    robot.start()
    frame = frame_of(make_twin(0))
    victim = RemotePolicy(server.address)
    valid = victim.message(frame, 0, True, 0, "").SerializeToString()
    rng = random.Random(0)
    channel = grpc.insecure_channel(server.address, options=[("grpc.max_send_message_length", 8 << 20)])
    act, opened = _raw_call(channel, "Act"), _raw_call(channel, "Open")
    wrong_shape = victim.message({**frame, "observation.state": np.zeros(7, np.float32)}, 0, True, 0, "")
    cases = ([lambda: rng.randbytes(rng.randint(1, 2000))] * 400
             + [lambda: valid[: rng.randint(1, len(valid) - 1)]] * 300
             + [lambda: rng.randbytes(2 << 20)] * 20
             + [lambda: wrong_shape.SerializeToString()] * 180
             + [lambda: wire.Observation(session_id="nope", step=1).SerializeToString()] * 100)
    codes = {}
    for make in cases:
        try:
            act(make(), timeout=10)
            codes["OK"] = codes.get("OK", 0) + 1
        except grpc.RpcError as exc:
            codes[exc.code().name] = codes.get(exc.code().name, 0) + 1
            assert exc.details(), "a refusal must say why"
    try:
        opened(b"\xff\xff\xff", timeout=5)
    except grpc.RpcError as exc:
        assert exc.code() == grpc.StatusCode.INVALID_ARGUMENT and "OpenRequest" in exc.details()
    robot.join(timeout=300)
    assert sum(codes.values()) == 1000
    assert set(codes) <= {"INVALID_ARGUMENT", "NOT_FOUND", "RESOURCE_EXHAUSTED"}, codes
    assert codes.get("RESOURCE_EXHAUSTED") == 20 and codes["INVALID_ARGUMENT"] >= 480
    # the robot beside them got every chunk, each the same as without them
    np.testing.assert_array_equal(np.array(good["result"].actions), np.array(reference))
    assert victim.act(frame, 0, episode_start=True).actions.shape == (10, 6)  # and the server still serves


class EndlessTwin:
    """The twin without its episode end, so the loop runs `max_steps` whatever the arm touches while it holds
    still (a touch of a spot would otherwise end the episode at a time that depends on the machine's load)."""

    def __init__(self, twin):
        self._twin = twin

    def __getattr__(self, name):
        if name in ("episode_index", "outcomes"):
            raise AttributeError(name)
        return getattr(self._twin, name)


def test_after_a_server_restart_the_robot_holds_still_then_goes_on_with_fresh_memory(engine, make_twin):
    first = PolicyServer(engine, port=0).start()
    port = first.port
    twin = make_twin(51)
    policy = RemotePolicy(first.address, robot_type="so101_twin", reconnect_s=30)
    loop = ControlLoop(EndlessTwin(twin), policy, LoopConfig(mode="async", realtime=True, fps=30, max_steps=160),
                       task=twin.task_instruction)
    servers = {}

    def restart():
        time.sleep(1.5)
        first.stop(grace=0)
        time.sleep(1.0)  # the server is gone for a second
        servers["second"] = PolicyServer(engine, port=port).start()

    restarter = threading.Thread(target=restart)
    restarter.start()
    result = loop.run_episode(0, 51)  # in this thread: the twin renders where it was made
    restarter.join()
    servers["second"].stop()
    assert result.steps == 160 and result.session_resets == 1
    actions = np.array(result.actions)
    still = np.all(actions[1:] == actions[:-1], axis=1)
    longest = max(len(run) for run in "".join("1" if s else "0" for s in still).split("0"))
    assert longest >= 15, "the arm should hold its last goal while the server is away"
    assert result.empty_ticks >= 15


def test_a_request_being_computed_when_the_server_stops_is_asked_again_of_the_next_one(engine, make_twin,
                                                                                      monkeypatch):
    """The server stops (grace 0) while it computes a robot's chunk: the robot's call ends unanswered, and it asks
    the server that comes back on the same port and goes on with fresh memory."""
    frame = frame_of(make_twin(0))
    first = PolicyServer(engine, port=0).start()
    client = RemotePolicy(first.address, reconnect_s=30)
    client.act(frame, 0, episode_start=True, seed=3)
    computing, act = threading.Event(), engine.act

    def slow_act(*args, **kwargs):
        computing.set()
        time.sleep(1.0)
        return act(*args, **kwargs)

    monkeypatch.setattr(engine, "act", slow_act)
    got: dict = {}

    def ask():
        try:
            got["reply"] = client.act(frame, 10)
        except Exception as exc:  # reported below
            got["error"] = exc

    asking = threading.Thread(target=ask, daemon=True)
    asking.start()
    assert computing.wait(30)
    first.stop(grace=0)
    monkeypatch.setattr(engine, "act", act)
    with PolicyServer(engine, port=first.port):
        asking.join(60)
    assert "error" not in got, got.get("error")
    reply = got["reply"]
    assert reply.extra["session_reset"] and client.session_resets == 1 and reply.actions.shape == (10, 6)
    client.close()


def test_a_call_the_server_cancels_is_asked_again(engine, server, make_twin, monkeypatch):
    """A server shutting down finds its calls no longer active and cancels them (NoLongerWanted): if the robot is
    still waiting it gets CANCELLED, and asks again rather than stopping the arm with an error."""
    from smolmem.serve.engine import NoLongerWanted

    frame = frame_of(make_twin(0))
    expected = LocalPolicy(engine).act(frame, 0, episode_start=True, seed=5).actions
    act, calls = engine.act, []

    def cancelled_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise NoLongerWanted("step 0: the server is stopping")
        return act(*args, **kwargs)

    monkeypatch.setattr(engine, "act", cancelled_once)
    client = RemotePolicy(server.address)
    np.testing.assert_array_equal(client.act(frame, 0, episode_start=True, seed=5).actions, expected)
    assert len(calls) == 2
    client.close()


def test_slow_and_silent_connections_do_not_hold_up_a_robot(engine, server, make_twin):
    """Twenty connections that send half a handshake and then nothing, and one that opens a session and goes
    quiet: a robot that connects afterwards is served as usual."""
    import socket

    host, port = server.address.rsplit(":", 1)
    stalled = []
    for _ in range(20):
        s = socket.create_connection((host, int(port)))
        s.sendall(b"PRI * HTTP/2.0\r\n")  # the start of an HTTP/2 preface, never finished
        stalled.append(s)
    quiet = RemotePolicy(server.address)  # holds a session, sends nothing more
    frame = frame_of(make_twin(0))
    try:
        client = RemotePolicy(server.address, timeout_s=20)
        start = time.perf_counter()
        assert client.act(frame, 0, episode_start=True).actions.shape == (10, 6)
        assert time.perf_counter() - start < 10
        assert quiet.session_id in server.sessions
    finally:
        for s in stalled:
            s.close()

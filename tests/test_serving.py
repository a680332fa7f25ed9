"""Policy server: msgpack-numpy codec, websocket round trip, malformed requests (CPU, debug preset)."""

from __future__ import annotations

import numpy as np
import pytest
from rollout_fixtures import write_debug_run

import sim
from policy.errors import PolicyError
from policy.inference import load_policy
from policy.serving import PolicyClient, ServerThread, packb, unpackb


def test_codec_round_trip_keeps_dtype_and_shape():
    msg = {
        "a": np.arange(12, dtype=np.float32).reshape(3, 4),
        "b": np.array([True, False]),
        "nested": {"c": [np.uint8(7), np.zeros((0, 3), np.int64)]},
        "s": "text",
        "x": 1.5,
    }
    out = unpackb(packb(msg))
    assert out["a"].dtype == np.float32 and out["a"].shape == (3, 4)
    np.testing.assert_array_equal(out["a"], msg["a"])
    assert out["b"].dtype == bool and out["nested"]["c"][0] == 7 and out["nested"]["c"][1].shape == (0, 3)
    assert out["s"] == "text" and out["x"] == 1.5


def test_codec_refuses_object_arrays_and_garbage():
    with pytest.raises(PolicyError, match="dtype"):
        packb({"a": np.array([object()])})
    with pytest.raises(PolicyError, match="malformed"):
        unpackb(b"\xc1\xc1\xc1")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    env = sim.make_env("aloha", "block_sorting", seed=0, fps=30, image_size=(48, 48))
    run = write_debug_run(tmp_path_factory.mktemp("run"), env.robot.dof_mask)
    policy = load_policy(run)
    obs = {
        "images": {c: env.render(c) for c in env.robot.cameras},
        "state": env.state(),
        "instruction": env.instruction.goal,
        "dof_mask": env.robot.dof_mask,
    }
    env.close()
    server = ServerThread(policy)
    yield server, policy, obs
    server.close()


def test_websocket_round_trip(served):
    server, policy, obs = served
    with PolicyClient(port=server.port) as client:
        assert client.metadata["horizon"] == policy.model.config.action.horizon
        assert client.metadata["action_dim"] == 26
        out = client.infer(obs)
    assert out["actions"].shape == (32, 26) and out["actions"].dtype == np.float32
    assert np.all(np.isfinite(out["actions"]))
    assert not out["actions"][:, 20:].any()  # aloha's masked base / lift / head stay zero
    assert {"infer_ms", "server_ms"} <= set(out["timing"])


def test_malformed_requests_get_errors_and_server_stays_up(served):
    server, _, obs = served
    with PolicyClient(port=server.port) as client:
        assert "malformed" in client.send_raw(b"\xc1 not msgpack")["error"]
        assert "binary" in client.send_raw("a text frame")["error"]
        assert "instruction" in client.send_raw(packb({"images": obs["images"]}))["error"]
        bad_state = {**obs, "state": np.zeros(3, np.float32)}
        with pytest.raises(PolicyError, match="state must have"):
            client.infer(bad_state)
        assert "must be a map" in client.send_raw(packb([1, 2, 3]))["error"]
        assert client.infer(obs)["actions"].shape == (32, 26)  # same connection still served
    with PolicyClient(port=server.port) as again:  # and new connections too
        assert again.infer(obs)["actions"].shape == (32, 26)
    assert server.server.errors >= 5


def test_rollout_through_the_server_and_a_lost_connection(served):
    from app.rollouts.engine import Rollout, RolloutConfig
    from app.rollouts.policy_worker import ThreadPolicy

    server, _, _ = served
    env = sim.make_env("aloha", "block_sorting", seed=0, fps=30, image_size=(48, 48))
    client = PolicyClient(port=server.port)
    remote = ThreadPolicy(client)
    try:
        r = Rollout(env, remote, RolloutConfig(clock="virtual", max_steps=200, latency_s=0.1))
        for _ in range(20):
            r.tick()
        assert r.chunks and r.latched is None and r.faults == []
        client.close()  # the connection goes away mid-rollout
        for _ in range(40):
            r.tick()
        assert r.latched is not None and r.latched.kind == "worker_died"
        assert "connection" in r.latched.message
    finally:
        remote.close()
        env.close()

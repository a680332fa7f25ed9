"""The execution-path oracles: expert chunks and dataset replay through the checkpoint's rollout path."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from app.cli import main as cli_main
from app.errors import AppError
from app.rollouts.eval import EvalConfig, evaluate, expert_progress, format_table
from sim.tasks.clone import clone_expert

TASK, SIZE = "switch_pressing", (16, 16)


def _actions(expert, env, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        a = expert.act(env.view)
        env.step(a)
        out.append(a)
    return np.array(out)


def test_clone_expert_is_independent_closures_included():
    """A clone run ahead on another env leaves the original (and its closure state) where it was."""
    a = sim.make_env("aloha", "block_sorting", seed=3, image_size=SIZE)
    b = sim.make_env("aloha", "block_sorting", seed=3, image_size=SIZE)
    try:
        original = a.task.expert(a.layout)
        first = _actions(original, a, 40)
        ahead = clone_expert(original)
        b.set_physics_state(a.physics_state())
        b.frame = a.frame
        _actions(ahead, b, 120)  # the clone picks a block: its grasp caches and turn counter move
        reference = sim.make_env("aloha", "block_sorting", seed=3, image_size=SIZE)
        try:
            fresh = reference.task.expert(reference.layout)
            expected = _actions(fresh, reference, 80)
        finally:
            reference.close()
        again = _actions(original, a, 40)
        np.testing.assert_allclose(np.concatenate([first, again]), expected, atol=1e-9)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("smooth,latency", [(True, 0.1), (False, 0.0)])
def test_expert_oracle_matches_the_expert_and_rejects_nothing(smooth, latency):
    report = evaluate(
        EvalConfig(
            checkpoint=None,
            tasks=(TASK,),
            episodes=1,
            seed=4,
            image_size=SIZE,
            workers=0,
            smooth=smooth,
            latency_s=latency,
            oracle="expert",
        )
    )
    t = report["tasks"][TASK]
    assert t["reference_progress"] == expert_progress(TASK, "aloha", 4, 30) == 100.0
    assert t["progress"] >= 0.95 * t["reference_progress"]
    assert t["chunks"]["rejected"] == 0 and t["chunks"]["executed"] >= 2
    assert "Reference" in format_table(report) and "Chunks exec/clip/rej" in format_table(report)


@pytest.mark.parametrize("task,seed,stats", [(TASK, 11, "pooled"), ("pot_lid_covering", 1000, "rows")])
def test_replay_oracle_reproduces_a_recorded_demo(tmp_path, task, seed, stats):
    """A press, and a pick-and-place (grasp, carry, release) through chunk-relative targets. (What
    cut pot_lid replays to 60%, targets clamped at 1.0 with quantiles pooled over every chunk row of
    50 demos, needs many episodes to show: one demo's own quantiles replay it in full either way;
    ``test_training_chunks_are_clamped_at_their_rows_quantiles`` pins the clamp, pooled and per row.)"""
    from collection import record_demos

    demos = record_demos(task, "aloha", 1, tmp_path, seed=seed, image_size=SIZE, progress=False, vcodec="h264")
    report = evaluate(
        EvalConfig(
            checkpoint=None,
            tasks=(),
            episodes=1,
            image_size=SIZE,
            workers=0,
            latency_s=0.1,
            oracle="replay",
            dataset=demos["dataset"],
            action_stats=stats,
        )
    )
    t = report["tasks"][task]
    ep = t["episodes"][0]
    assert ep["seed"] == seed and ep["reference_progress"] == demos["mean_progress"] == 100.0
    assert t["progress"] >= 0.9 * ep["reference_progress"] and t["chunks"]["rejected"] == 0


def test_oracle_configs_fail_clearly(capsys):
    with pytest.raises(AppError, match="unknown oracle 'psychic'; valid: expert, replay"):
        EvalConfig(checkpoint=None, tasks=(TASK,), oracle="psychic")
    with pytest.raises(AppError, match="needs --dataset"):
        EvalConfig(checkpoint=None, tasks=(), oracle="replay")
    with pytest.raises(AppError, match="unknown action_stats 'median'; valid: pooled, rows"):
        EvalConfig(checkpoint=None, tasks=(), oracle="replay", dataset="d", action_stats="median")
    with pytest.raises(AppError, match="needs a --checkpoint"):
        EvalConfig(checkpoint=None, tasks=(TASK,))
    with pytest.raises(AppError, match="set the replay oracle's clamp; a checkpoint keeps its own"):
        EvalConfig(checkpoint="ckpt", tasks=(TASK,), rotation_clip=1.0)
    with pytest.raises(AppError, match="action_clip must be a positive bound on normalised targets, got -1"):
        EvalConfig(checkpoint=None, tasks=(), oracle="replay", dataset="d", action_clip=-1.0)
    assert cli_main(["eval", "--oracle", "replay", "--episodes", "1"]) == 2
    assert "needs --dataset" in capsys.readouterr().err


def test_replay_past_the_demos_end_holds_its_last_target(tmp_path):
    """Re-anchoring the last chunk on each new pose walked the arm away by its tracking error per re-plan."""
    from app.rollouts.engine import Rollout, RolloutConfig
    from app.rollouts.oracles import ReplayOracle, replay_episodes
    from app.rollouts.policy_worker import ThreadPolicy
    from collection import record_demos
    from sim import action_space as A

    demos = record_demos(
        TASK, "aloha", 1, tmp_path, seed=11, image_size=SIZE, progress=False, max_frames=20, vcodec="h264"
    )
    tset, rows = replay_episodes(demos["dataset"])
    traj, n = tset.trajectory(0), rows[0]["frames"]
    env = sim.make_env("aloha", TASK, seed=11, image_size=SIZE)
    offsets = []  # (2,) mm from the demo's last target, per tick after the demo

    def on_frame(_, target) -> None:
        if env.frame >= n + 5:
            pos = np.stack([target.arms[a].pos for a in A.ARMS])
            offsets.append(np.linalg.norm(pos - traj.target_pos[-1], axis=1) * 1e3)

    policy = ThreadPolicy(ReplayOracle(tset, 0, env))
    try:
        cfg = RolloutConfig(clock="virtual", smooth=False, latency_s=0.034, max_steps=n + 120)
        Rollout(env, policy, cfg, on_frame=on_frame).run()
    finally:
        policy.close()
        env.close()
    assert len(offsets) > 100 and np.max(offsets) < 10.0, np.max(offsets)

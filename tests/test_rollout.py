"""Rollouts: ruckig chunk seams, safety holds, the policy worker, evaluation JSON, cached sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rollout_fixtures import write_debug_run
from scipy.spatial.transform import Rotation

import sim
from app.rollouts.engine import Rollout, RolloutConfig
from app.rollouts.eval import EvalConfig, check_report, evaluate, format_table, write_report
from app.rollouts.policy_worker import PolicyWorker, ThreadPolicy
from policy.errors import PolicyError
from policy.inference import InferenceConfig, load_policy, resolve_checkpoint
from sim import action_space as A
from sim.chunk_executor import ChunkExecutor, ExecutorLimits
from sim.safety import Fault, check_chunk, check_targets, chunk_targets, hold_target, limits_for

TASK, FPS, SIZE = "block_sorting", 30, (48, 48)


# -- chunk execution ------------------------------------------------------------------------------


def _pose(dx: float = 0.0, yaw: float = 0.0):
    return {
        "left": (np.array([0.3 + dx, 0.2, 0.2]), Rotation.from_euler("z", yaw).as_matrix()),
        "right": (np.array([0.3, -0.2, 0.2]), Rotation.from_euler("x", 0.4).as_matrix()),
    }


def _chunk(shift: float, turn: float, grip: float, base: float, rows: int = 30) -> np.ndarray:
    c = np.zeros((rows, A.ACTION_DIM))
    for arm in A.ARMS:
        pos, rot, g = A.ARM_SLICES[arm]
        c[:, pos] = np.linspace(0.0, shift, rows)[:, None] * np.array([1.0, -0.5, 0.3])
        c[:, rot] = [
            A.matrix_to_rot6d(Rotation.from_rotvec([0.2 * turn * k / rows, 0, turn * k / rows]).as_matrix())
            for k in range(rows)
        ]
        c[:, g] = grip
    c[:, A.BASE_VEL] = [base, -base / 2, 2 * base]
    c[:, A.LIFT] = 0.05
    return c


def _execute(smooth: bool) -> list[A.WholeBodyTarget]:
    """Three chunks whose seams jump (new start poses, reversed motions), each cut short by latency."""
    mask = np.ones(A.ACTION_DIM, dtype=bool)
    ex = ChunkExecutor(FPS, smooth=smooth)
    start = _pose()
    ex.reset(A.WholeBodyTarget({a: A.EETarget(*start[a], 1.0) for a in A.ARMS}, np.zeros(3), 0.0, np.zeros(2)))
    out = []
    plan = [
        (_pose(), _chunk(0.08, 0.5, 0.2, 0.3), 0, 12),
        (_pose(0.03, 0.2), _chunk(-0.08, -0.6, 0.9, -0.3), 4, 14),
        (_pose(-0.02, -0.1), _chunk(0.05, 0.3, 0.0, 0.0), 6, 40),
    ]
    for pose, chunk, skip, ticks in plan:
        ex.set_chunk(chunk_targets(chunk, pose, mask), skip)
        out += [ex.step() for _ in range(ticks)]
    return out


def _derivatives(targets: list[A.WholeBodyTarget]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Finite-difference velocity and acceleration of every smoothed quantity of the executed trajectory."""
    pos = np.array([[t.arms[a].pos for a in A.ARMS] for t in targets])  # (T, 2, 3)
    rots = [[t.arms[a].rot for a in A.ARMS] for t in targets]
    omega = np.array(
        [
            [Rotation.from_matrix(rots[k + 1][i] @ rots[k][i].T).as_rotvec() * FPS for i in range(2)]
            for k in range(len(rots) - 1)
        ]
    )  # (T-1, 2, 3) spatial angular velocity
    grip = np.array([[t.arms[a].gripper for a in A.ARMS] for t in targets])
    lift = np.array([[t.lift] for t in targets])
    base = np.array([t.base_vel for t in targets])

    def va(x):
        v = np.diff(x, axis=0) * FPS
        return v, np.diff(v, axis=0) * FPS

    return {
        "position": va(pos),
        "rotation": (omega, np.diff(omega, axis=0) * FPS),
        "gripper": va(grip),
        "lift": va(lift),
        "base_linear": (base[:, :2], va(base[:, :2])[0]),
        "base_angular": (base[:, 2:], va(base[:, 2:])[0]),
    }


def test_ruckig_seams_stay_within_limits():
    limits = ExecutorLimits()
    smooth, raw = _derivatives(_execute(True)), _derivatives(_execute(False))
    violations = 0
    for name, (v, a) in smooth.items():
        lim = getattr(limits, name)
        norm = np.abs(v).max()
        assert norm <= lim.velocity * 1.01, f"{name} velocity {norm:.3f} > {lim.velocity}"
        assert np.abs(a).max() <= lim.acceleration * 1.05, (
            f"{name} acceleration {np.abs(a).max():.3f} > {lim.acceleration}"
        )
        rv, ra = raw[name]
        violations += int(np.abs(ra).max() > lim.acceleration * 1.05)
    assert violations >= 3  # the same chunks executed raw jump at the seams: the check can fail


def test_a_gripper_closing_mid_motion_does_not_hold_the_arm_back():
    """Every grasp of a demo: the arms move on while the gripper target steps shut (the experts step it).

    With ruckig's time synchronisation every coordinate waited for the slowest, the closing gripper,
    and the smoothed arm fell ~60 mm behind its rows; a trained pot_lid policy lost its grasps.
    """
    pose = _pose()
    ex = ChunkExecutor(FPS)
    ex.reset(A.WholeBodyTarget({a: A.EETarget(*pose[a], 1.0) for a in A.ARMS}, np.zeros(3), 0.0, np.zeros(2)))
    chunk = _chunk(0.2, 0.0, 1.0, 0.0)  # 0.2 m along a line in one second, gripper open ...
    for arm in A.ARMS:
        chunk[10:, A.ARM_SLICES[arm][2]] = 0.0  # ... and shut from row 10 on
    rows = chunk_targets(chunk, pose, np.ones(A.ACTION_DIM, dtype=bool))
    ex.set_chunk(rows)
    out = [ex.step() for _ in range(len(rows) - 1)]
    # Tick k commands row k + 1 (one row of lookahead) once ruckig has caught up.
    lag = max(
        np.linalg.norm(out[k].arms[a].pos - rows.pos[k + 1, i]) for k in range(len(out)) for i, a in enumerate(A.ARMS)
    )
    assert lag < 0.008, f"the arm fell {lag * 1000:.1f} mm behind its rows"
    shut = min(k for k in range(len(out)) if all(out[k].arms[a].gripper < 0.05 for a in A.ARMS))
    assert shut - 9 <= 8, f"the gripper took {shut - 9} ticks to close"  # 15 at the old (3, 40, 800)


def test_target_velocity_beyond_limit_is_clamped_not_raised():
    ex = ChunkExecutor(FPS)
    pose = _pose()
    ex.reset(A.WholeBodyTarget({a: A.EETarget(*pose[a], 1.0) for a in A.ARMS}, np.zeros(3), 0.0, np.zeros(2)))
    fast = _chunk(1.5, 3.0, 1.0, 5.0)  # 1.5 m in one second: 3x the velocity limit
    ex.set_chunk(chunk_targets(fast, pose, np.ones(A.ACTION_DIM, dtype=bool)))
    targets = [ex.step() for _ in range(20)]
    v, _ = _derivatives(targets)["position"]
    assert np.abs(v).max() <= ExecutorLimits().position.velocity * 1.01


# -- safety ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def env():
    e = sim.make_env("aloha", TASK, seed=0, fps=FPS, image_size=SIZE)
    yield e
    e.close()


def test_safety_rejects_nan_and_out_of_limit_targets(env):
    mask = env.robot.dof_mask
    pose = env.controller.current_pose()
    ok = np.zeros((5, A.ACTION_DIM))
    for arm in A.ARMS:
        ok[:, A.ARM_SLICES[arm][1]] = A.IDENTITY_ROT6D
        ok[:, A.ARM_SLICES[arm][2]] = 1.05  # a small overshoot is clipped
    limits = limits_for(env)
    t = chunk_targets(ok, pose, mask)
    verdict = check_targets(t, limits, 0)
    assert verdict.ok and t.gripper.max() == 1.0 and verdict.clipped["gripper"] == pytest.approx(0.05)
    nan = ok.copy()
    nan[2, A.LEFT_POS] = np.nan
    fault = check_chunk(nan, 7)
    assert fault.kind == "non_finite" and "left_dx" in fault.message and fault.frame == 7
    far = ok.copy()
    far[3, A.RIGHT_POS] = [0.0, 0.0, 3.0]
    fault = check_targets(chunk_targets(far, pose, mask), limits, 0).fault
    assert fault.kind == "workspace" and "m outside the workspace box" in fault.message
    # Saturating is safe for a gripper opening: clipped however far, never rejected.
    wide = ok.copy()
    wide[:, A.LEFT_GRIP] = 1.6
    t = chunk_targets(wide, pose, mask)
    verdict = check_targets(t, limits, 0)
    assert verdict.ok and t.gripper.max() == 1.0 and verdict.clipped["gripper"] == pytest.approx(0.6)
    # A target a little outside the box is projected onto it; the correction is reported.
    hi = np.asarray(limits.workspace_hi)
    near = ok.copy()
    near[:, A.LEFT_POS] = hi - pose["left"][0] + [0.0, 0.0, 0.05]
    t = chunk_targets(near, pose, mask)
    verdict = check_targets(t, limits, 0)
    assert verdict.ok and verdict.clipped["workspace"] == pytest.approx(0.05, abs=1e-6)
    assert np.all(t.pos[:, 0] <= hi + 1e-9)
    with pytest.raises(sim.SimError, match="unknown fault kind"):
        Fault("oops", "", 0)


# -- policy ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, env):
    return write_debug_run(tmp_path_factory.mktemp("run"), env.robot.dof_mask)


@pytest.fixture(scope="module")
def policy(run_dir):
    torch.set_num_threads(1)
    return load_policy(run_dir)


def _obs(env):
    return {
        "images": {c: env.render(c) for c in env.robot.cameras},
        "state": env.state(),
        "instruction": env.instruction.goal,
        "dof_mask": env.robot.dof_mask,
    }


def test_load_policy_resolves_run_dir_and_rejects_bad_paths(run_dir, policy, tmp_path):
    files = resolve_checkpoint(run_dir)
    assert files.directory.name == "step_000005" and files.step == 5
    assert resolve_checkpoint(files.directory).model_dir == files.model_dir
    assert resolve_checkpoint(files.model_dir).stats_path == files.stats_path  # a bare model folder: stats one level up
    with pytest.raises(PolicyError, match="run dir"):
        resolve_checkpoint(tmp_path)
    with pytest.raises(PolicyError, match="not a folder"):
        resolve_checkpoint(tmp_path / "missing")
    meta = policy.metadata
    assert meta["cuda_graph"] is False and meta["fused"] is False and meta["device"] == "cpu"  # auto on CPU: plain
    with pytest.raises(PolicyError, match="needs CUDA|unavailable"):
        load_policy(run_dir, InferenceConfig(cuda_graph="on", device="cpu"))


def test_cached_and_uncached_sampling_agree_through_policy(run_dir, policy, env):
    obs = _obs(env)
    uncached = load_policy(run_dir, InferenceConfig(use_cache=False))
    noise = np.random.default_rng(0).normal(size=(32, 26)).astype(np.float32)
    a = policy.infer(obs, noise=noise)["actions"]
    b = uncached.infer(obs, noise=noise)["actions"]
    assert a.shape == (32, 26)
    np.testing.assert_allclose(a, b, atol=1e-5)
    c = policy.infer(obs, noise=noise + 1.0)["actions"]
    assert np.abs(a - c).max() > 1e-4  # the noise matters: the comparison is not vacuous


def test_rollout_runs_and_is_rubric_scored_with_latency_compensation(policy, env):
    env.reset(0)
    source = ThreadPolicy(policy)
    try:
        r = Rollout(env, source, RolloutConfig(clock="virtual", max_steps=45, latency_s=0.2))
        res = r.run()
    finally:
        source.close()
    assert res["steps"] == 45 and env.frame == 45
    assert res["chunks"] >= 2 and res["rejected_chunks"] == 0 and res["faults"] == []
    assert res["skipped_actions"] == [math.ceil(0.2 * FPS)] * res["chunks"]  # latency-compensated start row
    assert 0.0 <= res["progress"] <= 100.0 and isinstance(res["rubric"], list) and res["success"] is False
    assert res["latency_s"]["median"] > 0
    # The requests overlapped execution: a new chunk always became current before the old one ran out.
    starts = [c.frame for c in r.chunks]
    assert all(b - a <= r.horizon for a, b in zip(starts, starts[1:]))


def test_the_checkpoint_sets_how_many_rows_a_rollout_executes(env):
    """Rollouts execute the rows a checkpoint's contract names (its recipe's ``execute_rows``, recorded
    by the trainer: tests/test_trainer.py), capped at the model's horizon; an explicit horizon
    overrides; a source with no contract (an oracle, a peer) executes one second."""

    class Source:
        def __init__(self, contract):
            self.metadata = {"horizon": 32, "contract": contract}

    assert Rollout(env, Source({"execute_rows": 20}), RolloutConfig(clock="virtual")).horizon == 20
    assert Rollout(env, Source({"execute_rows": 50}), RolloutConfig(clock="virtual")).horizon == 32
    assert Rollout(env, Source({"execute_rows": 20}), RolloutConfig(clock="virtual", horizon=7)).horizon == 7
    assert Rollout(env, Source(None), RolloutConfig(clock="virtual")).horizon == env.fps


def _ee(env):
    return np.concatenate([env.view.ee_pose_base(a)[0] for a in A.ARMS])


def test_nan_chunks_hold_the_robot_with_a_reason(tmp_path, env):
    run = write_debug_run(tmp_path / "nan", env.robot.dof_mask, nan_output=True)
    env.reset(0)
    source = ThreadPolicy(load_policy(run))
    try:
        start = _ee(env)
        res = Rollout(env, source, RolloutConfig(max_steps=20, latency_s=0.1)).run()
    finally:
        source.close()
    assert res["rejected_chunks"] >= 1 and {f["kind"] for f in res["faults"]} == {"non_finite"}
    assert "NaN" in res["faults"][0]["message"]
    assert np.abs(_ee(env) - start).max() < 0.01  # held still


def test_worker_death_holds_the_robot_and_reports_it(run_dir, env):
    env.reset(0)
    worker = PolicyWorker(run_dir, threads=1)
    try:
        meta = worker.start()
        assert meta["horizon"] == 32
        r = Rollout(env, worker, RolloutConfig(clock="virtual", max_steps=400, latency_s=0.1))
        for _ in range(12):
            r.tick()
        assert r.chunks and r.latched is None
        worker.kill()
        held_from = None
        for _ in range(60):
            r.tick()
            if r.latched is not None and held_from is None:
                held_from = _ee(env)
        assert r.latched is not None and r.latched.kind == "worker_died"
        assert "exit code" in r.result()["held_by"]["message"]
        assert np.abs(_ee(env) - held_from).max() < 0.01
        assert not np.any(hold_target(env).base_vel)
    finally:
        worker.close()


# -- evaluation -----------------------------------------------------------------------------------


def test_eval_json_schema_and_table(run_dir, tmp_path):
    cfg = EvalConfig(
        checkpoint=str(run_dir), tasks=(TASK,), episodes=2, image_size=SIZE, max_steps=15, workers=0, latency_s=0.1
    )
    report = evaluate(cfg)
    check_report(report)
    eps = report["tasks"][TASK]["episodes"]
    assert [e["seed"] for e in eps] == [0, 1] and all(e["steps"] == 15 for e in eps)
    assert report["step"] == 5 and 0.0 <= report["average"]["progress"] <= 100.0
    path = write_report(report, tmp_path / "eval.json")
    import json

    check_report(json.loads(path.read_text()))
    table = format_table(report)
    assert "Block Sorting" in table and "Average" in table
    with pytest.raises(Exception, match="not an evaluation report"):
        check_report({"format": "x"})


def test_fuse_model_swaps_modules_in_place_and_back(policy):
    from policy.inference import fuse_model, unfuse_model
    from policy.inference.fused import FusedAttention, FusedRMSNorm

    model = policy.model
    keys = list(model.state_dict())
    with pytest.raises(PolicyError, match="CUDA"):
        fuse_model(model)  # refused without CUDA: the plain path stays
    n = fuse_model(model, force=True)
    try:
        assert n > 0 and isinstance(model.decoder.norm, FusedRMSNorm)
        assert isinstance(model.decoder.layers[0].self_attn, FusedAttention)
        assert list(model.state_dict()) == keys  # same parameters, same names
    finally:
        assert unfuse_model(model) == n
    assert type(model.decoder.norm).__name__ == "RMSNorm"


# -- CUDA only ------------------------------------------------------------------------------------

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (this machine has no GPU)")


@cuda
def test_cuda_graph_matches_plain_path(run_dir, env):
    obs = _obs(env)
    plain = load_policy(run_dir, InferenceConfig(device="cuda", dtype="float32", cuda_graph="off", fused="off"))
    graphed = load_policy(run_dir, InferenceConfig(device="cuda", dtype="float32", cuda_graph="on", fused="off"))
    noise = np.random.default_rng(1).normal(size=(32, 26)).astype(np.float32)
    for _ in range(2):  # second call replays the captured graph
        np.testing.assert_allclose(
            graphed.infer(obs, noise=noise)["actions"], plain.infer(obs, noise=noise)["actions"], atol=1e-4
        )


@cuda
def test_fused_kernels_match_plain_path(run_dir, env):
    obs = _obs(env)
    plain = load_policy(run_dir, InferenceConfig(device="cuda", dtype="float32", cuda_graph="off", fused="off"))
    fused = load_policy(run_dir, InferenceConfig(device="cuda", dtype="float32", cuda_graph="off", fused="on"))
    noise = np.random.default_rng(2).normal(size=(32, 26)).astype(np.float32)
    np.testing.assert_allclose(
        fused.infer(obs, noise=noise)["actions"], plain.infer(obs, noise=noise)["actions"], atol=1e-4
    )


def test_ask_answer_groundings_are_drawn_at_camera_scale():
    from app.rollouts.ask import POINT_COLOR, annotate_answer
    from policy.config import WallOSSConfig

    image = np.zeros((96, 96, 3), np.uint8)
    cfg = WallOSSConfig.preset("debug")  # the model sees this image at 56 x 56
    out = annotate_answer("here <point>[28,14]</point>", {"head": image}, cfg)
    assert out["groundings"] == [{"kind": "point", "coords": [28, 14]}] and out["grounding_error"] is None
    assert tuple(out["image"][24, 48]) == POINT_COLOR and not out["image"][70, 20].any()
    assert not image.any()  # drawn on a copy
    bad = annotate_answer("<point>[1]</point>", {"head": image}, cfg)
    assert bad["image"] is None and "malformed" in bad["grounding_error"]


def test_rollout_driver_drives_a_studio_env_in_realtime(run_dir, tmp_path):
    """The studio hook's contract: next_target(fallback) holds until the worker is ready, then drives."""
    import time

    from app.rollouts.driver import RolloutDriver, wait_until
    from app.studio import Studio, StudioConfig

    studio = Studio(StudioConfig(data_dir=tmp_path / "data", threads=False, image_size=SIZE))
    driver = RolloutDriver(studio, run_dir)
    try:
        held = studio.command.snapshot()
        assert driver.next_target(held) is held  # still loading: the teleop command (holding) is used
        driver.start()
        assert wait_until(driver, ("running", "failed"), 120) == "running", driver.status.message
        for _ in range(25):
            studio.env.step_targets(driver.next_target(studio.command.snapshot()))
            time.sleep(1 / FPS)
        s = driver.snapshot()
        assert s.steps == 25 and s.chunks >= 1 and s.latency_s > 0 and s.held_by is None
        assert len(s.chunk_paths) == 2 and s.chunk_paths[0].shape[1] == 3
        # Stop (the Rollouts panel runs it on a thread: closing the worker takes seconds) takes effect
        # within one control tick: the chunk in flight is abandoned and the held command is used.
        import threading

        stopper = threading.Thread(target=driver.stop)
        t0 = time.monotonic()
        stopper.start()
        while driver.status.state == "running" and time.monotonic() - t0 < 1 / FPS:
            time.sleep(0.001)
        held = studio.command.snapshot()
        assert driver.next_target(held) is held and time.monotonic() - t0 < 1 / FPS + 0.05
        stopper.join(30)
    finally:
        driver.stop()
        studio.close()
    assert driver.status.state == "stopped"

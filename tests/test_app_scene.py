"""Scene mirroring into a real viser server, the real-time loop, and the lock's bookkeeping."""

from __future__ import annotations

import socket
import time

import mujoco
import numpy as np
import pytest

from app.errors import AppError
from app.live.scene_mirror import SceneMirror, capsule_mesh, moving_bodies, visual_geoms
from app.live.session import OperatorLock
from app.live.sim_loop import SimLoop


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def env():
    from app.studio import tasks_for
    from sim.env import make_env

    e = make_env("aloha", tasks_for("aloha")[0], seed=0, fps=30, image_size=(32, 32))
    e.reset(seed=0)
    return e


def test_mirror_sends_geometry_once_then_moving_poses(env):
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        data = env.view.data
        mirror = SceneMirror(server.scene, env.model, data.xpos, data.xquat, root="/t", atomic=server.atomic)
        geoms = visual_geoms(env.model)
        meshes = sum(g.type == mujoco.mjtGeom.mjGEOM_MESH for g in geoms)
        assert mirror.geom_count == len(geoms) and meshes > 0  # every visual geom, meshes included
        moving = moving_bodies(env.model)
        assert set(mirror.moving_ids) == {b for b in mirror.frames if moving[b]}
        assert not moving[0] and moving[mirror.moving_ids].all()
        assert mirror.update(data.xpos, data.xquat) == 0  # nothing moved yet: nothing sent
        xpos = data.xpos.copy()
        xpos[mirror.moving_ids[0]] += 0.01
        assert mirror.update(xpos, data.xquat) == 1
        frame = mirror.frames[int(mirror.moving_ids[0])]
        assert np.allclose(frame.position, xpos[mirror.moving_ids[0]])
    finally:
        server.stop()


def test_capsule_mesh_is_closed_and_sized():
    verts, faces = capsule_mesh(0.05, 0.2)
    assert faces.max() < len(verts)
    assert verts[:, 2].max() == pytest.approx(0.25) and verts[:, 2].min() == pytest.approx(-0.25)
    assert np.linalg.norm(verts[:, :2], axis=1).max() == pytest.approx(0.05, rel=1e-5)


def test_loop_runs_in_real_time_and_survives_errors():
    ticks, errors = [], []

    def tick():
        ticks.append(time.perf_counter())
        if len(ticks) == 3:
            raise RuntimeError("bad tick")

    loop = SimLoop(tick, fps=50, on_error=errors.append)
    loop.start()
    time.sleep(0.6)
    loop.stop()
    assert 15 <= len(ticks) <= 32  # about 30 ticks in 0.6 s, never a catch-up burst
    assert len(errors) == 1 and "bad tick" in str(errors[0])
    with pytest.raises(AppError, match="fps must be positive"):
        SimLoop(tick, fps=0)


def test_lock_notifies_and_requires():
    lock = OperatorLock()
    seen = []
    lock.on_change(seen.append)
    lock.take(4)
    lock.take(4)  # re-taking is a no-op
    with pytest.raises(AppError, match="browser 4 is operating"):
        lock.take(5)
    assert not lock.release(5)
    lock.require(4)
    assert lock.release(4)
    with pytest.raises(AppError, match="nobody"):
        lock.require(4)
    assert seen == [4, None]


def test_a_new_layout_of_the_same_geometry_moves_bodies_and_sends_no_mesh():
    import viser

    from sim.env import make_env

    env = make_env("aloha", "color_block_sorting", seed=0, image_size=(32, 32))
    other = make_env("aloha", "switch_pressing", seed=0, image_size=(32, 32))
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        mirror = SceneMirror(server.scene, env.model, env.data.xpos, env.data.xquat, root="/t")
        before = {b: f.position.copy() for b, f in mirror.frames.items()}
        env.reset(seed=1)  # the blocks and patches elsewhere, the same geoms
        added = []
        scene = server.scene
        for name in ("add_mesh_simple", "add_box", "add_frame"):
            original = getattr(scene, name)
            setattr(scene, name, lambda *a, _o=original, **k: added.append(a[0]) or _o(*a, **k))
        assert mirror.follow(env.model, env.data.xpos, env.data.xquat)
        assert added == []  # nothing new in the scene: only poses were sent
        moved = [b for b, f in mirror.frames.items() if not np.allclose(f.position, before[b])]
        static_moved = [b for b in moved if not moving_bodies(env.model)[b]]
        assert static_moved  # the fixed patches too, which update() never moves
        for b, f in mirror.frames.items():
            assert np.allclose(f.position, env.data.xpos[b]) and np.allclose(f.wxyz, env.data.xquat[b])
        assert not mirror.follow(other.model, other.data.xpos, other.data.xquat)  # other geometry
    finally:
        server.stop()
        env.close()
        other.close()

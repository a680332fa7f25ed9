"""What leaving out of a frame what its camera cannot see (``sim.frustum_cull``: off-screen geoms, a
skybox the floor hides) buys per camera, and that it draws the same pixels.

Steps each task's scripted expert and at
every ``--every``-th frame renders each camera twice, alternating which way goes first: with
``Env.cull_offscreen`` on and off. It prints, per robot / task / camera, the median ms of each way,
their ratio, how many geoms a frame left out, in how many frames the skybox was, and how many frames
differed by any pixel (must be 0).

Run: ``MUJOCO_GL=egl python benchmarks/frustum_cull.py [--size 224] [--frames 300] [--every 5]
[--cases aloha:color_block_sorting,mobile_aloha:block_sorting]``
"""

from __future__ import annotations

import argparse
import statistics
import time

from sim.env_defaults import configure_environment

configure_environment(render_worker=True)  # draw as a save's render worker does (llvmpipe on this thread)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.env import make_env  # noqa: E402
from sim.frustum_cull import culled  # noqa: E402


def run_case(robot: str, task: str, size: int, frames: int, every: int) -> None:
    env = make_env(robot, task, seed=0, image_size=(size, size))
    expert = env.task.expert(env.layout)
    times = {c: {True: [], False: []} for c in env.robot.cameras}
    left_out = {c: [] for c in env.robot.cameras}
    no_sky = {c: 0 for c in env.robot.cameras}
    differing = 0
    for c in env.robot.cameras:
        env.render(c, size, size)  # GL start-up is not what we time
    for k in range(frames):
        if env.done or expert.done:
            env.reset()
            expert = env.task.expert(env.layout)
        env.step(expert.act(env.view))
        if k % every:
            continue
        for c in env.robot.cameras:
            order = (True, False) if (k // every) % 2 else (False, True)
            imgs = {}
            for cull in order:
                env.cull_offscreen = cull
                t0 = time.perf_counter()
                imgs[cull] = env.render(c, size, size)
                times[c][cull].append(1e3 * (time.perf_counter() - t0))
            differing += int(not np.array_equal(imgs[True], imgs[False]))
            r = env._renderers[(size, size)]
            r.update_scene(env.data, camera=c)
            with culled(r.scene, 1.0) as n:
                left_out[c].append(n)
                no_sky[c] += not r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX]
    ngeom = env.model.ngeom
    for c in env.robot.cameras:
        on, off = statistics.median(times[c][True]), statistics.median(times[c][False])
        print(
            f"{robot} / {task} / {c} @{size}²: {off:.2f} ms drawn whole, {on:.2f} ms culled ({on / off:.2f}x); "
            f"left out {statistics.median(left_out[c]):.0f} of {ngeom} geoms (median), the skybox in {no_sky[c]} of "
            f"{len(times[c][True])} frames"
        )
    total_on = sum(statistics.median(times[c][True]) for c in env.robot.cameras)
    total_off = sum(statistics.median(times[c][False]) for c in env.robot.cameras)
    print(
        f"{robot} / {task}: all cameras {total_off:.1f} -> {total_on:.1f} ms a frame ({total_on / total_off:.2f}x); "
        f"frames with any pixel different: {differing}"
    )
    env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--frames", type=int, default=300, help="control ticks stepped per case")
    p.add_argument("--every", type=int, default=5, help="render every n-th tick")
    p.add_argument("--cases", default="aloha:color_block_sorting,mobile_aloha:block_sorting")
    args = p.parse_args()
    for case in args.cases.split(","):
        robot, task = case.split(":")
        run_case(robot, task, args.size, args.frames, args.every)


if __name__ == "__main__":
    main()

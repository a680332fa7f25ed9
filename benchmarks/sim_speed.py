"""Simulation speed: physics steps/s, IK ms per control tick, render ms per camera frame, demo recording frames/s.

Run: ``MUJOCO_GL=egl python benchmarks/sim_speed.py [--robot aloha|mobile_aloha|all] [--task NAME]``.
Without ``--task`` it uses a built-in one-box scene; with it, a registered task's scene.
"""

from __future__ import annotations

import argparse
import time

from sim.env_defaults import configure_environment

configure_environment()  # before anything imports mujoco

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim import action_space as A  # noqa: E402
from sim import scene  # noqa: E402
from sim.env import Env, make_env  # noqa: E402
from sim.rotations import axis_angle_to_matrix, matrix_to_rot6d  # noqa: E402
from sim.tasks.base import Expert, Instruction, Layout, RubricStep, SimError, Task, register, task_names  # noqa: E402


@register
class _BenchBox(Task):
    name = "bench_box"
    title = "Benchmark Box"
    description = "one box on the table, for timing"
    steps = (RubricStep("never", 10.0, "never scored"),)

    def sample_layout(self, seed: int) -> Layout:
        return Layout(seed, {"xy": scene.WORKSPACE.sample(np.random.default_rng(seed), 0.05).tolist()})

    def build(self, spec: mujoco.MjSpec, layout: Layout) -> None:
        scene.add_table(spec)
        body = spec.worldbody.add_body(name="box", pos=[*layout.params["xy"], scene.TABLE_HEIGHT + 0.02])
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02] * 3, mass=0.05)

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction("do nothing", ())

    def evaluate(self, view, layout, scored) -> set[str]:
        return set()

    def expert(self, layout: Layout) -> Expert:
        raise SimError("no expert")


def physics_steps_per_s(env: Env, n: int = 3000) -> float:
    env.reset()
    t0 = time.perf_counter()
    mujoco.mj_step(env.model, env.data, nstep=n)
    return n / (time.perf_counter() - t0)


def wander_action(rng: np.random.Generator) -> np.ndarray:
    """Small random EE motions: representative IK load without leaving the workspace."""
    a = np.zeros(A.ACTION_DIM)
    for arm in A.ARMS:
        pos, rot, grip = A.ARM_SLICES[arm]
        a[pos] = rng.normal(scale=0.01, size=3)
        a[rot] = matrix_to_rot6d(axis_angle_to_matrix(rng.normal(size=3), 0.03))
        a[grip] = rng.uniform()
    return a


def control_tick_ms(env: Env, ticks: int = 150) -> tuple[float, float]:
    """Median (IK ms, whole env.step ms) per control tick."""
    env.reset()
    rng = np.random.default_rng(0)
    ik, total = [], []
    for _ in range(ticks):
        t0 = time.perf_counter()
        env.step(wander_action(rng))
        total.append(1e3 * (time.perf_counter() - t0))
        ik.append(env.controller.last_ik_ms)
    return float(np.median(ik)), float(np.median(total))


def render_ms(env: Env, size: int, camera: str, n: int = 15) -> float:
    env.render(camera, size, size)  # first call creates the GL context
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        env.render(camera, size, size)
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--robot", default="all", choices=["all", "aloha", "mobile_aloha"])
    p.add_argument("--task", default="bench_box", help=f"one of: {', '.join(task_names())}")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--demo-task", default="color_block_sorting", help="task whose scripted demos are recorded")
    p.add_argument("--demo-frames", type=int, default=60, help="frames per recorded demo episode")
    args = p.parse_args()
    robots = ["aloha", "mobile_aloha"] if args.robot == "all" else [args.robot]
    for robot in robots:
        env = make_env(robot, args.task, fps=args.fps)
        steps = physics_steps_per_s(env)
        ik, tick = control_tick_ms(env)
        print(
            f"{robot} / {args.task}: physics {steps:,.0f} steps/s (dt {env.model.opt.timestep * 1e3:.3f} ms, "
            f"{env.substeps} substeps per {args.fps} fps tick)"
        )
        print(
            f"  IK {ik:.2f} ms per control tick; env.step {tick:.2f} ms (= {1e3 / tick:.0f} ticks/s, "
            f"{1e3 / tick / args.fps:.1f}x real time)"
        )
        for cam in env.robot.cameras:
            small, large = render_ms(env, 224, cam), render_ms(env, 448, cam)
            print(f"  render {cam}: {small:.1f} ms @224x224, {large:.1f} ms @448x448")
        env.close()
    # Recording: the scripted expert, three 224² cameras rendered per frame, LeRobot + MCAP save.
    from record_speed import bench_demos

    r = bench_demos(args.demo_task, 224, args.demo_frames, 3, "libsvtav1")
    print(
        f"demo recording ({args.demo_task}, aloha, 3 cameras @224x224): rollout+render {r['rollout']:.1f} "
        f"frames/s | save {r['save']:.1f} frames/s | end to end {r['end_to_end']:.1f} frames/s"
    )


if __name__ == "__main__":
    main()

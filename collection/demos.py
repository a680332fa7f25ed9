"""Scripted demonstrations: run a task's expert in simulation and record every frame.

Frame ``k`` of an episode holds the observation at control tick ``k`` (state, physics state, the
three camera images), the action the expert chose from it, and the joint targets that action set.
A rubric step that scored while stepping from tick ``k`` is logged on frame ``k + 1`` (or on the last
frame) in the MCAP file.

Rendering is most of the cost (about three quarters of a frame's CPU at 224²; the rest is the
rollout, the video encoders and their statistics, and the MCAP file: ``benchmarks/record_speed.py``),
and it is a function of the physics state. So the rollout records physics only and the save draws
the cameras from each frame's physics state in a pool of render processes (``workers``, default:
every core; ``collection.render_pool``), while the next episodes roll out. Episodes go into one
dataset, in seed order, through the recorder's single save queue.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, replace
from pathlib import Path

from tqdm import tqdm

from collection.annotations import EpisodeAnnotation
from collection.encoding import DEFAULT_CODEC
from collection.errors import CollectionError
from collection.from_env import describe_event, observe, rubric_marks, schema_from_env
from collection.names import safe_child
from collection.recorder import Recorder
from collection.render_pool import PooledRenderer, RenderPool, Scene, default_workers
from collection.segments import segments_from_rubric

log = logging.getLogger(__name__)


def _rollout(env, rec: Recorder, max_frames: int | None) -> int:
    """Run the expert until the env or the expert is done; returns the number of frames recorded."""
    expert = env.task.expert(env.layout)
    limit = env.task.max_steps if max_frames is None else min(max_frames, env.task.max_steps)
    rec.start_episode(env.instruction.goal)
    carried: tuple[str, ...] = ()  # events observed on the frame being recorded
    last = None
    for _ in range(limit):
        obs = observe(env, images=False)  # drawn at save time, from the physics state
        action = expert.act(env.view)
        out = env.step(action)
        frame = replace(obs, action=action, joint_targets=env.joint_targets(), events=carried)
        carried = tuple(describe_event(e, env.rubric.progress) for e in out["rubric_events"])
        if last is not None:
            rec.add_frame(last)
        last = frame
        if env.done or expert.done:
            break
    if last is not None:
        rec.add_frame(replace(last, events=last.events + carried))
    return rec.num_frames


def _annotation(env, task: str, robot: str, seed: int, num_frames: int) -> EpisodeAnnotation:
    marks = rubric_marks(env)
    keys = [s.key for s in env.task.steps]
    return EpisodeAnnotation(
        task=task,
        robot=robot,
        source="scripted",
        instruction=env.instruction.goal,
        seed=seed,
        paraphrases=tuple(env.instruction.paraphrases),
        segments=segments_from_rubric(env.instruction.steps, keys, marks, num_frames),
        rubric=marks,
        progress=float(env.rubric.progress),
        success=bool(env.rubric.success),
        tags=("demo",),
        num_frames=num_frames,
    )


def _scene_of(pending) -> Scene | None:
    """The scene a demo episode stopped by a killed run was recorded in (its hand-over context)."""
    spec = pending.context.get("demo_scene")
    try:
        return Scene(
            **{**spec, "image_size": tuple(spec["image_size"]), "cameras": tuple(spec["cameras"] or ()) or None}
        )
    except (TypeError, KeyError) as e:
        log.warning("pending episode %s has no demo scene (%r); it stays pending", pending.name, e)
        return None


def record_demos(
    task: str,
    robot: str,
    episodes: int,
    root: Path,
    seed: int = 0,
    fps: int = 30,
    image_size: tuple[int, int] = (224, 224),
    progress: bool = True,
    dataset: str | None = None,
    max_frames: int | None = None,
    vcodec: str = DEFAULT_CODEC,
    workers: int | None = None,
) -> dict:
    """Record ``episodes`` scripted episodes (seeds ``seed .. seed + episodes - 1``).

    The dataset is ``root / dataset`` (default name ``<robot>_<task>``; the name is checked so it
    cannot leave ``root``) and is appended to when it already exists with the same setup.
    ``max_frames`` caps each episode below the task's own ``max_steps``; ``workers`` render
    processes draw the cameras (default: one per core). Demo episodes a killed run had recorded but
    not saved are drawn and saved first. Returns a JSON-serialisable summary: per-episode frames,
    task progress, success and files written, and how many stopped episodes were ``resumed``.
    """
    from sim.env import make_env

    if episodes <= 0:
        raise CollectionError(f"episodes must be positive, got {episodes}")
    workers = default_workers() if workers is None else workers
    if not isinstance(workers, int) or workers < 1:
        raise CollectionError(f"workers must be a positive integer, got {workers!r}")
    path = safe_child(root, dataset or f"{robot}_{task}", "dataset name")
    t0 = time.perf_counter()
    env = make_env(robot, task, seed=seed, fps=fps, image_size=tuple(image_size))
    schema = schema_from_env(env)
    rows, futures = [], []
    bar = tqdm(total=episodes, desc=f"{task} demos", unit="ep", disable=not progress)
    pool = RenderPool(workers)
    pool.warm_up(Scene(robot, task, seed, tuple(image_size), fps), wait=False)  # starts during the first rollout

    def render_pending(pending):
        scene = _scene_of(pending)
        return None if scene is None else PooledRenderer(pool, scene)

    try:
        with Recorder(path, schema, vcodec=vcodec, render_pending=render_pending) as rec:
            resumed = rec.resumed
            for i in range(episodes):
                ep_seed = seed + i
                t_ep = time.perf_counter()
                env.reset(ep_seed)
                if schema_from_env(env) != schema:
                    raise CollectionError(
                        f"seed {ep_seed} builds a scene whose recorded features differ from seed {seed}'s "
                        f"(physics state {env.physics_state().shape[0]} vs {schema.physics_state_dim})"
                    )
                n = _rollout(env, rec, max_frames)
                ann = _annotation(env, task, robot, ep_seed, n)
                scene = Scene(robot, task, ep_seed, tuple(image_size), fps, tuple(schema.cameras))
                futures.append(
                    rec.save_episode_async(
                        ann, render=PooledRenderer(pool, scene), context={"demo_scene": asdict(scene)}
                    )
                )
                rows.append(
                    {
                        "seed": ep_seed,
                        "frames": n,
                        "progress": ann.progress,
                        "success": ann.success,
                        "record_seconds": round(time.perf_counter() - t_ep, 3),
                    }
                )
            for row, fut in zip(rows, futures, strict=True):  # the bar moves as episodes are saved
                saved = fut.result()
                bar.update(1)
                bar.set_postfix(progress=f"{row['progress']:.0f}%", frames=row["frames"])
                if progress:  # one line per episode
                    bar.write(
                        f"episode {saved.index} (seed {row['seed']}): {saved.num_frames} frames, "
                        f"progress {row['progress']:.0f}%, saved in {saved.seconds:.1f} s"
                    )
                row.update(saved=saved)
    finally:
        bar.close()
        env.close()
        pool.close()
    for row in rows:
        saved = row.pop("saved")
        row.update(episode_index=saved.index, files=list(saved.files), save_seconds=round(saved.seconds, 3))
    seconds = time.perf_counter() - t0
    frames = sum(r["frames"] for r in rows)
    return {
        "task": task,
        "robot": robot,
        "dataset": str(path),
        "fps": fps,
        "image_size": list(image_size),
        "episodes": rows,
        "resumed": len(resumed),
        "frames": frames,
        "mean_progress": sum(r["progress"] for r in rows) / len(rows),
        "success_rate": sum(r["success"] for r in rows) / len(rows),
        "seconds": round(seconds, 3),
        "frames_per_second": round(frames / seconds, 3),
    }

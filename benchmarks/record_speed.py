"""Recording speed in frames/s (medians), each as a fraction of the bare-render rate of the same run.

0. ``bare render``: one process stepping the sim and rendering the three cameras, and one such
   process per core at once (their sum): the most any recording can reach on this machine.
1. ``stages``: per-frame cost of each stage of a save, measured alone (render from physics state,
   lerobot ``add_frame`` with streaming encoding per codec, MCAP JPEG, parquet + metadata).
2. ``save``: a recorder saving pre-rolled episodes whose images are drawn by a render pool of
   ``--workers`` processes (the studio's background save; ``--nice`` as the studio runs it).
3. ``demos``: ``record_demos`` end to end with ``--workers`` render processes.
4. ``--levers``: ``demos`` again in fresh processes, adding one speed-up at a time (lerobot's own
   settings; + image statistics on a pixel grid; + the next episode's renders
   started while the previous one seals; + sealing reloads only the newest episode-metadata file;
   + lerobot's per-save image embedding skipped for tables with no image column; + image statistics
   on every 4th frame; + that metadata file read with pyarrow instead of ``datasets``; + x264's
   ``ultrafast`` preset),
   ``--rounds`` times in turn, each run right after a bare
   render of its own (the machine's speed drifts), so each lever's gain is measured in one run.

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 python benchmarks/record_speed.py [--size 224] [--frames 90]
[--episodes 3] [--task color_block_sorting] [--codecs h264,libsvtav1] [--workers N] [--skip-demos]
[--levers] [--rounds 2]``
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import tempfile
import time
from pathlib import Path

from sim.env_defaults import configure_environment

configure_environment()  # before anything imports mujoco, huggingface_hub or tokenizers

from collection import EpisodeAnnotation, Recorder  # noqa: E402


def bare_render(task: str, size: int, frames: int) -> float:
    """frames/s of one process stepping the expert's rollout and rendering every camera."""
    importlib.import_module(f"sim.tasks.{task}")
    from collection.from_env import render_cameras
    from sim.env import make_env

    env = make_env("aloha", task, seed=0, image_size=(size, size))
    expert = env.task.expert(env.layout)
    render_cameras(env)  # GL start-up is not what we time
    t0 = time.perf_counter()
    for _ in range(frames):
        env.step(expert.act(env.view))
        render_cameras(env)
    rate = frames / (time.perf_counter() - t0)
    env.close()
    return rate


def _bare_worker(args) -> float:
    return bare_render(*args)


def bare_render_parallel(task: str, size: int, frames: int, workers: int) -> float:
    """Sum of ``workers`` bare-render processes running at once."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        return sum(pool.map(_bare_worker, [(task, size, frames)] * workers))


def rollout(task: str, size: int, frames: int, seed: int):
    """One scripted episode recorded without images (what the studio's control loop keeps)."""
    from collection.from_env import observe, schema_from_env
    from sim.env import make_env

    env = make_env("aloha", task, seed=seed, image_size=(size, size))
    expert = env.task.expert(env.layout)
    out = []
    for _ in range(frames):
        f = observe(env, images=False)
        f.action = expert.act(env.view)
        env.step(f.action)
        f.joint_targets = env.joint_targets()
        out.append(f)
    schema = schema_from_env(env)
    env.close()
    return schema, out, env.instruction.goal


def bench_stages(task: str, size: int, frames: int, codecs: list[str]) -> dict:
    """ms per frame of each save stage alone, single-threaded caller."""
    from collection.mcap_writer import encode_jpeg
    from sim.env import make_env

    schema, eps, goal = rollout(task, size, frames, 0)
    env = make_env("aloha", task, seed=0, image_size=(size, size))
    t0 = time.perf_counter()
    images = []
    for f in eps:
        env.set_physics_state(f.physics_state)
        images.append({c: env.render(c) for c in schema.cameras})
    out = {"render": (time.perf_counter() - t0) / frames * 1e3}
    env.close()
    t0 = time.perf_counter()
    for im in images:
        for a in im.values():
            encode_jpeg(a)
    out["mcap_jpeg"] = (time.perf_counter() - t0) / frames * 1e3
    for f, im in zip(eps, images, strict=True):
        f.images = im
    for codec in codecs:
        with (
            tempfile.TemporaryDirectory() as tmp,
            Recorder(Path(tmp) / "ds", schema, vcodec=codec, write_mcap=False) as rec,
        ):
            rec.start_episode(goal)
            for f in eps:
                rec.add_frame(f)
            t0 = time.perf_counter()  # images given: lerobot add_frame + streaming encode + parquet + stats
            rec.save_episode(EpisodeAnnotation(task, "aloha", "scripted", goal))
            out[f"lerobot_{codec}"] = (time.perf_counter() - t0) / frames * 1e3
    return out


def bench_save(task: str, size: int, frames: int, episodes: int, codec: str, workers: int, nice: int) -> list[float]:
    """frames/s of background saves drawn by a render pool (the studio's path), per episode."""
    from collection.render_pool import PooledRenderer, RenderPool, Scene

    rolled = [rollout(task, size, frames, seed) for seed in range(episodes + 1)]
    rates = []
    with tempfile.TemporaryDirectory() as tmp, RenderPool(workers, nice=nice) as pool:
        pool.warm_up(Scene("aloha", task, 0, (size, size)))
        with Recorder(Path(tmp) / "ds", rolled[0][0], vcodec=codec) as rec:
            for seed, (_, eps, goal) in enumerate(rolled):
                rec.start_episode(goal)
                for f in eps:
                    rec.add_frame(f)
                scene = Scene("aloha", task, seed, (size, size))
                saved = rec.save_episode(
                    EpisodeAnnotation(task, "aloha", "scripted", goal, seed=seed), render=PooledRenderer(pool, scene)
                )
                rates.append(frames / saved.seconds)
    return rates[1:]  # the first pays for lerobot's start-up


def bench_demos(task: str, size: int, frames: int, episodes: int, codec: str, workers: int) -> dict:
    importlib.import_module(f"sim.tasks.{task}")  # registers the task
    from collection import record_demos

    with tempfile.TemporaryDirectory() as tmp:
        s = record_demos(
            task,
            "aloha",
            episodes,
            Path(tmp),
            image_size=(size, size),
            progress=False,
            max_frames=frames,
            vcodec=codec,
            workers=workers,
        )
    return {"end_to_end": s["frames_per_second"], "frames": s["frames"]}


LEVERS = (
    "lerobot defaults",
    "+ stats on a pixel grid",
    "+ early next-episode renders",
    "+ seal reloads one metadata file",
    "+ no image embedding of video-only tables",
    "+ stats on every 4th frame",
    "+ seal reads that file with pyarrow",
    "+ x264 ultrafast",
)


def _episodes_file_via_datasets(root: Path, latest: dict):
    """Levers 3-5: the sealed episode's metadata file through ``datasets`` (a builder and a cache)."""
    import datasets
    from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

    path = DEFAULT_EPISODES_PATH.format(
        chunk_index=latest["meta/episodes/chunk_index"][0], file_index=latest["meta/episodes/file_index"][0]
    )
    episodes = datasets.Dataset.from_parquet(str(root / path))
    return episodes.select_columns([k for k in episodes.features if not k.startswith("stats/")])


def _demos_with_levers(n: int, a) -> float:
    """``bench_demos`` in a child process with the first ``n`` levers of :data:`LEVERS` on."""
    import json
    import subprocess
    import sys

    code = (
        "import json, sys; sys.argv = sys.argv[:1]\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import record_speed as rs, collection.recorder as r, collection.encoding as enc\n"
        "from lerobot.datasets import lerobot_dataset as ld, utils as lu, compute_stats as cs, video_utils as vu\n"
        "stats_class, codec_options = cs.RunningQuantileStats, vu._get_codec_options\n"
        "def tune():\n"
        "    enc.tune_lerobot_saving()\n"
        f"    ld.embed_images = ld.embed_images if {n >= 4} else lu.embed_images\n"
        f"    cs.RunningQuantileStats = cs.RunningQuantileStats if {n >= 5} else stats_class\n"
        f"    vu._get_codec_options = vu._get_codec_options if {n >= 7} else codec_options\n"
        f"r.tune_lerobot_saving = tune if {n >= 1} else (lambda: None)\n"
        f"r.Recorder._start_next_drawing = r.Recorder._start_next_drawing if {n >= 2} else (lambda self, s: None)\n"
        "from lerobot.datasets.utils import load_episodes\n"
        f"r._episodes_file_of = r._episodes_file_of if {n >= 6} else rs._episodes_file_via_datasets if {n >= 3} "
        "else (lambda root, latest: load_episodes(root))\n"
        f"print(json.dumps(rs.bench_demos({a.task!r}, {a.size}, {a.frames}, {a.episodes}, 'h264', {a.workers})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["end_to_end"]


def bench_levers(a) -> None:
    """Each run's rate over a 2-process bare render measured just before it: this machine's speed
    drifts by 2x within minutes, so only adjacent figures compare."""
    ratios: dict[int, list[float]] = {n: [] for n in range(len(LEVERS))}
    rates: dict[int, list[float]] = {n: [] for n in range(len(LEVERS))}
    for _ in range(a.rounds):
        for n in ratios:
            bare = bare_render_parallel(a.task, a.size, a.frames, a.workers)
            rates[n].append(_demos_with_levers(n, a))
            ratios[n].append(rates[n][-1] / bare)
    base = statistics.median(ratios[0])
    for n, name in enumerate(LEVERS):
        med = statistics.median(ratios[n])
        print(
            f"demos, {name:30s}: median {med:.2f} of the bare render just before it, {med / base:.2f}x "
            f"lerobot's settings  (frames/s: {', '.join(f'{r:.1f}' for r in rates[n])}; "
            f"ratios: {', '.join(f'{r:.2f}' for r in ratios[n])})"
        )


def main() -> None:
    from collection.render_pool import default_workers

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--frames", type=int, default=90, help="frames per episode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--task", default="color_block_sorting")
    p.add_argument("--codecs", default="h264,libsvtav1")
    p.add_argument("--workers", type=int, default=default_workers(), help="render processes (default: all cores)")
    p.add_argument("--nice", type=int, default=15, help="render workers' nice value in the save benchmark")
    p.add_argument("--skip-demos", action="store_true")
    p.add_argument("--levers", action="store_true", help="only measure each speed-up of demos (section 4)")
    p.add_argument("--rounds", type=int, default=2, help="rounds of --levers")
    a = p.parse_args()
    codecs = a.codecs.split(",")
    from collection.encoding import STATS_SIDE

    print(
        f"# {a.episodes} episodes x {a.frames} frames, 3 cameras at {a.size}x{a.size}, "
        f"{default_workers()} usable CPUs, {a.workers} render workers; "
        f"image stats on a grid of <= {STATS_SIDE} px a side"
    )
    if a.levers:  # on its own: it measures its own bare renders
        bench_levers(a)
        return
    bare1 = bare_render(a.task, a.size, a.frames)
    bare_n = bare_render_parallel(a.task, a.size, a.frames, a.workers)
    print(
        f"bare render: 1 process {bare1:.1f} frames/s | {a.workers} processes {bare_n:.1f} frames/s "
        f"({bare_n / bare1:.2f}x)"
    )
    st = bench_stages(a.task, a.size, a.frames, codecs)
    print("stages (ms/frame, 3 cameras): " + " | ".join(f"{k} {v:.1f}" for k, v in st.items()))
    save = bench_save(a.task, a.size, a.frames, a.episodes, codecs[0], a.workers, a.nice)
    med = statistics.median(save)
    print(
        f"save ({codecs[0]}, {a.workers} render workers, nice {a.nice}): median {med:.1f} frames/s "
        f"= {med / bare_n:.2f} of the {a.workers}-process bare render ({med / bare1:.2f} of 1 process)"
    )
    if not a.skip_demos:
        r = bench_demos(a.task, a.size, a.frames, a.episodes, codecs[0], a.workers)
        print(
            f"demos ({codecs[0]}, {a.workers} workers): end to end {r['end_to_end']:.1f} frames/s "
            f"= {r['end_to_end'] / bare_n:.2f} of the {a.workers}-process bare render "
            f"({r['frames']} frames incl. start-up)"
        )


if __name__ == "__main__":
    main()

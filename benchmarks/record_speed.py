"""Recording speed in frames/s (medians), each as a fraction of the bare-render rate of the same run.

0. ``bare render``: one process stepping the sim and rendering the three cameras, and one such
   process per core at once (their sum), set up both as the render pool's workers are and as other
   processes are; the faster is the most any recording can reach on this machine.
1. ``stages``: per-frame cost of each stage of a save, measured alone (render from physics state,
   lerobot ``add_frame`` with streaming encoding per codec, MCAP JPEG, parquet + metadata; and the
   H.264 save with its MCAP file, whose cameras are the video's own frames).
2. ``save``: a recorder saving pre-rolled episodes whose images are drawn by a render pool of
   ``--workers`` processes (the studio's background save; ``--nice`` as the studio runs it).
3. ``demos``: ``record_demos`` end to end with ``--workers`` render processes.
4. ``--levers``: ``demos`` again in fresh processes, adding one speed-up at a time (lerobot's own
   settings; + image statistics on a pixel grid; + the next episode's renders started while the
   previous one seals; + sealing reloads only the newest episode-metadata file; + lerobot's
   per-save image embedding skipped for tables with no image column; + image statistics counted as
   pixel values instead of binned into lerobot's histograms; + that metadata file read with pyarrow
   instead of ``datasets``; + x264's ``ultrafast`` preset; + the MCAP file's cameras taken from the
   video's frames instead of a JPEG each; + llvmpipe drawing on the render worker's own thread),
   ``--rounds`` times in turn (from lever ``--first`` on), each run right after a bare render of its
   own (the machine's speed drifts), so each lever's gain is measured in one run.
5. ``--interleave``: ``wall-studio demos`` end to end against a bare render of as many processes,
   the two taking turns on the machine a second at a time (SIGSTOP / SIGCONT), ``--rounds`` times:
   this machine's speed swings by 2x within seconds, so a bare render timed minutes before or after
   a run is a poor reference for it. ``--demos-tree`` times another checkout's demos (an A/B).

Measured with ``--interleave`` on this 2-core machine (color_block_sorting, 224² x 3 cameras, H.264,
2 render workers; the bare render set up as the workers are):

    wall-studio demos, 20 episodes (8,188 frames)       0.782, 0.788 of the bare render (47.8, 53.4 frames/s)
    10 episodes (4,029 frames), before these two levers  0.701, 0.703 (42.4, 45.9 frames/s)
      + MCAP from the video's frames                     0.721 (39.8 frames/s)
      + llvmpipe on one thread                           0.762, 0.757 (50.1, 48.4 frames/s)

(fewer episodes pay more for the start-up). The bare render itself drew 72.7 frames/s set up as a
render worker against 56.0 as another process, in one run.

Since renders leave out what each camera cannot see (``sim.frustum_cull``, 0.84x the time of a frame
of color_block_sorting's three cameras), the bare render they are compared with is faster too, and
demos' own work (the expert's rollout, encoding, parquet) counts for more of a frame, 20 episodes:

    with culling                                        0.749, 0.746 (50.4, 48.3 frames/s)
      + the garbage collector's full scans skip the imports' objects   0.756 (53.7 frames/s)

and on another day (the machine faster), an A/B of image statistics counted as pixel values
(``collection.pixel_stats``) against lerobot's histograms on every 4th frame:

    histograms, every 4th frame (--demos-tree)          0.736 (58.5 frames/s)
    pixel-value counts, every frame                     0.781, 0.790, 0.789 (61.9, 70.8, 67.0 frames/s)

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 python benchmarks/record_speed.py [--size 224] [--frames 90]
[--episodes 3] [--task color_block_sorting] [--codecs h264,libsvtav1] [--workers N] [--skip-demos]
[--levers] [--rounds 2] [--first 0] [--interleave] [--demos-tree PATH]``
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import tempfile
import time
from pathlib import Path

from sim.env_defaults import configure_environment

configure_environment()  # before anything imports mujoco, huggingface_hub or tokenizers

from collection import EpisodeAnnotation, Recorder  # noqa: E402


def _bare_frames(task: str, size: int):
    """One process stepping the expert's rollout and rendering every camera, a frame per ``next``; the
    same layout again when the expert is done, so the scene keeps moving."""
    importlib.import_module(f"sim.tasks.{task}")
    from collection.from_env import render_cameras
    from sim.env import make_env

    env = make_env("aloha", task, seed=0, image_size=(size, size))
    expert = env.task.expert(env.layout)
    render_cameras(env)  # GL start-up is not what we time
    try:
        while True:
            if env.done or expert.done:
                env.reset()
                expert = env.task.expert(env.layout)
            env.step(expert.act(env.view))
            render_cameras(env)
            yield
    finally:
        env.close()


def bare_render(task: str, size: int, frames: int) -> float:
    """frames/s of one process stepping the expert's rollout and rendering every camera."""
    drawn = _bare_frames(task, size)
    next(drawn)  # the first frame pays for the start-up
    t0 = time.perf_counter()
    for _ in range(frames):
        next(drawn)
    rate = frames / (time.perf_counter() - t0)
    drawn.close()
    return rate


def _bare_worker(args) -> float:
    return bare_render(*args)


def _bare_init(worker_settings: bool) -> None:
    configure_environment(render_worker=worker_settings)  # before the worker first imports mujoco


def bare_render_parallel(task: str, size: int, frames: int, workers: int, worker_settings: bool = True) -> float:
    """Sum of ``workers`` bare-render processes running at once, set up as the render pool's workers
    are (``sim.env_defaults.WORKER_DEFAULTS``), or without ``worker_settings`` as any other process
    (llvmpipe then hands each draw to a thread per core)."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_bare_init, initargs=(worker_settings,)
    ) as pool:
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
    for codec, mcap in [(c, False) for c in codecs] + [("h264", True)]:
        with (
            tempfile.TemporaryDirectory() as tmp,
            Recorder(Path(tmp) / "ds", schema, vcodec=codec, write_mcap=mcap) as rec,
        ):
            rec.start_episode(goal)
            for f in eps:
                rec.add_frame(f)
            t0 = time.perf_counter()  # images given: lerobot add_frame + streaming encode + parquet + stats
            rec.save_episode(EpisodeAnnotation(task, "aloha", "scripted", goal))
            out[f"lerobot_{codec}" + ("+mcap" if mcap else "")] = (time.perf_counter() - t0) / frames * 1e3
    return out


def save_rolled(rec: Recorder, pool, task: str, size: int, rolled: list):
    """Save ``rollout`` episodes (seed = position) whose images ``pool`` draws, as the studio's
    background save does; yields each ``SavedEpisode``."""
    from collection.render_pool import PooledRenderer, Scene

    for seed, (_, eps, goal) in enumerate(rolled):
        rec.start_episode(goal)
        for f in eps:
            rec.add_frame(f)
        scene = Scene("aloha", task, seed, (size, size))
        ann = EpisodeAnnotation(task, "aloha", "scripted", goal, seed=seed)
        yield rec.save_episode(ann, render=PooledRenderer(pool, scene))


def bench_save(task: str, size: int, frames: int, episodes: int, codec: str, workers: int, nice: int) -> list[float]:
    """frames/s of background saves drawn by a render pool (the studio's path), per episode."""
    from collection.render_pool import RenderPool, Scene

    rolled = [rollout(task, size, frames, seed) for seed in range(episodes + 1)]
    with tempfile.TemporaryDirectory() as tmp, RenderPool(workers, nice=nice) as pool:
        pool.warm_up(Scene("aloha", task, 0, (size, size)))
        with Recorder(Path(tmp) / "ds", rolled[0][0], vcodec=codec) as rec:
            rates = [frames / saved.seconds for saved in save_rolled(rec, pool, task, size, rolled)]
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
    "+ stats as pixel-value counts",
    "+ seal reads that file with pyarrow",
    "+ x264 ultrafast",
    "+ MCAP from the video's frames",
    "+ llvmpipe on one thread",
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
        # lerobot's class squares uint8 pixels into overflow: before lever 5 the grid is float32, as it was
        f"    cs.auto_downsample_height_width = enc.stats_pixels if {n >= 5} else lambda im, *a: enc.stats_pixels(im).astype('float32')\n"
        f"    vu._get_codec_options = vu._get_codec_options if {n >= 7} else codec_options\n"
        f"r.tune_lerobot_saving = tune if {n >= 1} else (lambda: None)\n"
        f"r.Recorder._start_next_drawing = r.Recorder._start_next_drawing if {n >= 2} else (lambda self, s: None)\n"
        "from lerobot.datasets.utils import load_episodes\n"
        f"r._episodes_file_of = r._episodes_file_of if {n >= 6} else rs._episodes_file_via_datasets if {n >= 3} "
        "else (lambda root, latest: load_episodes(root))\n"
        f"r.mcap_video_format = r.mcap_video_format if {n >= 8} else (lambda vcodec: None)\n"
        f"print(json.dumps(rs.bench_demos({a.task!r}, {a.size}, {a.frames}, {a.episodes}, 'h264', {a.workers})))\n"
    )
    env = dict(os.environ)
    if n < 9:  # render workers keep llvmpipe's default, a rasteriser thread per core
        env["LP_NUM_THREADS"] = str(os.cpu_count())
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])["end_to_end"]


def bench_levers(a) -> None:
    """Each run's rate over a 2-process bare render measured just before it: this machine's speed
    drifts by 2x within minutes, so only adjacent figures compare."""
    ratios: dict[int, list[float]] = {n: [] for n in range(a.first, len(LEVERS))}
    rates: dict[int, list[float]] = {n: [] for n in ratios}
    for _ in range(a.rounds):
        for n in ratios:
            bare = bare_render_parallel(a.task, a.size, a.frames, a.workers)
            rates[n].append(_demos_with_levers(n, a))
            ratios[n].append(rates[n][-1] / bare)
    base = statistics.median(ratios[a.first])
    for n in ratios:
        med = statistics.median(ratios[n])
        print(
            f"demos, {LEVERS[n]:30s}: median {med:.2f} of the bare render just before it, {med / base:.2f}x "
            f"'{LEVERS[a.first]}'  (frames/s: {', '.join(f'{r:.1f}' for r in rates[n])}; "
            f"ratios: {', '.join(f'{r:.2f}' for r in ratios[n])})"
        )


def _bare_forever(task: str, size: int, counter: str) -> None:
    """A bare render (as :func:`bare_render`, set up as a render worker) until killed; the frames drawn
    so far are kept in the 8 bytes of the file ``counter``."""
    fd = os.open(counter, os.O_RDWR | os.O_CREAT)
    for n, _ in enumerate(_bare_frames(task, size), start=1):
        os.pwrite(fd, n.to_bytes(8, "little"), 0)


def interleaved(a, slice_s: float = 1.0) -> tuple[float, float, int]:
    """``wall-studio demos`` end to end and a bare render of ``a.workers`` processes, taking turns on
    the machine (each process group stopped with SIGSTOP while the other runs, ``slice_s`` seconds
    each), so both meet the same machine: this one's speed swings by 2x within seconds, which
    comparing runs made minutes apart cannot average out. Returns (demos frames/s, bare frames/s,
    demos frames), each over the time it ran."""
    import signal
    import subprocess
    import sys

    def group(cmd: list[str], cwd: str | None = None) -> subprocess.Popen:
        out = subprocess.DEVNULL
        return subprocess.Popen(cmd, start_new_session=True, stdout=out, stderr=out, cwd=cwd)

    def signal_all(procs, sig) -> None:
        for proc in procs:
            os.killpg(proc.pid, sig)

    with tempfile.TemporaryDirectory() as tmp:
        counters = [str(Path(tmp) / f"bare{i}") for i in range(a.workers)]
        me = [sys.executable, __file__, "--task", a.task, "--size", str(a.size), "--bare-forever"]
        bare = [group([*me, c]) for c in counters]
        demos = group(
            [sys.executable, "-m", "app.cli", "demos", "--task", a.task, "--episodes", str(a.episodes)]
            + ["--image-size", str(a.size), "--workers", str(a.workers), "--root", str(Path(tmp) / "data")],
            cwd=a.demos_tree,
        )
        signal_all([demos], signal.SIGSTOP)

        def drawn() -> int:
            return sum(int.from_bytes(Path(c).read_bytes() or bytes(8), "little") for c in counters if Path(c).exists())

        while drawn() < 10 * a.workers:  # the bare processes' start-up is not what we time
            time.sleep(0.1)
        signal_all(bare, signal.SIGSTOP)
        demos_s = bare_s = 0.0
        bare_frames = 0
        try:
            while demos.poll() is None:
                signal_all([demos], signal.SIGCONT)
                t0 = time.perf_counter()
                while demos.poll() is None and time.perf_counter() - t0 < slice_s:
                    time.sleep(0.01)
                if demos.poll() is None:
                    signal_all([demos], signal.SIGSTOP)
                demos_s += time.perf_counter() - t0
                n0, t0 = drawn(), time.perf_counter()
                signal_all(bare, signal.SIGCONT)
                time.sleep(slice_s)
                signal_all(bare, signal.SIGSTOP)
                bare_s += time.perf_counter() - t0
                bare_frames += drawn() - n0
        finally:
            signal_all(bare, signal.SIGKILL)
            if demos.poll() is None:
                signal_all([demos], signal.SIGKILL)
        if demos.returncode != 0:
            raise RuntimeError(f"wall-studio demos failed (exit {demos.returncode})")
        import pyarrow.parquet as pq

        frames = sum(pq.ParquetFile(f).metadata.num_rows for f in Path(tmp, "data").glob("*/data/*/*.parquet"))
    return frames / demos_s, bare_frames / bare_s, frames


def bench_interleaved(a) -> None:
    ratios = []
    for r in range(a.rounds):
        demos, bare, frames = interleaved(a)
        ratios.append(demos / bare)
        print(
            f"interleaved round {r + 1}: wall-studio demos {demos:.1f} frames/s end to end ({a.episodes} episodes, "
            f"{frames} frames), bare render {bare:.1f} frames/s over the same seconds: ratio {demos / bare:.3f}"
        )
    print(f"interleaved: median ratio {statistics.median(ratios):.3f} over {a.rounds} rounds")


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
    p.add_argument("--first", type=int, default=0, help="the first lever --levers measures (0: lerobot's defaults)")
    p.add_argument(
        "--interleave",
        action="store_true",
        help="only time `wall-studio demos` (--episodes, --workers) against a bare render, taking turns (--rounds)",
    )
    p.add_argument("--demos-tree", default=None, help="--interleave times the demos of this checkout (an A/B)")
    p.add_argument("--bare-forever", metavar="COUNTER", help=argparse.SUPPRESS)  # a process of --interleave
    a = p.parse_args()
    if a.bare_forever:
        configure_environment(render_worker=True)
        _bare_forever(a.task, a.size, a.bare_forever)
        return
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
    if a.interleave:
        bench_interleaved(a)
        return
    bare1 = bare_render(a.task, a.size, a.frames)
    bare_w = bare_render_parallel(a.task, a.size, a.frames, a.workers)
    bare_d = bare_render_parallel(a.task, a.size, a.frames, a.workers, worker_settings=False)
    bare_n = max(bare_w, bare_d)  # the limit: whichever set-up renders faster on this machine
    print(
        f"bare render: 1 process {bare1:.1f} frames/s | {a.workers} processes {bare_w:.1f} frames/s set up as "
        f"render workers, {bare_d:.1f} as other processes ({bare_n / bare1:.2f}x one process)"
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

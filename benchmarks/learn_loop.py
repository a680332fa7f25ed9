"""The whole loop on this machine: scripted demos -> train -> rubric-scored rollouts on held-out layouts.

    .venv/bin/python benchmarks/learn_loop.py --task switch_pressing --episodes 50             # Wall-OSS cpu preset
    .venv/bin/python benchmarks/learn_loop.py --task switch_pressing --episodes 50 --policy wall act
    .venv/bin/python benchmarks/learn_loop.py --task pot_lid_covering --episodes 50 --image-size 112 \
        --preset cpu84 --steps 6400 --minutes 44 --eval-every 11                            # pick-and-place
    .venv/bin/python benchmarks/learn_loop.py --smoke                                       # seconds: CI's version

20 held-out layouts, with the recipe's flow loss on the velocity (the default): switch_pressing as in the
first line with ``--seed 3``, beside a second training run, 3,905 calibrated steps, 81.5% in 44.7 min with
its demos; pot_lid_covering as in the third (6,400 steps), 63.0% with seed 0 after 70.8 training minutes
beside a second run, 52.5% with ``--seed 1``. With ``--loss action`` (the report's, the earlier default),
on a fast day: switch_pressing at 6,607 steps 72.5% in 30 min with its demos (seed 0), 60.0% with
``--seed 1`` (72.5% on 60 held-out layouts); pot_lid_covering at 6,400 steps 61.5% in 35 min (3,600
steps took 61 min on a slower day).
LeRobot's ACT on the same pot_lid demos (``--policy act --minutes 32.5 --eval-every 8``, 112 px, the
same one training thread): 557 steps in 32.6 min, 4.0% (12.0% at step 550); its L1 loss fell 0.65 -> 0.08.

Demos use layout seeds ``1000 + i``; evaluation uses seeds ``0 .. eval_episodes - 1``, never seen in
training. Every ``--eval-every`` minutes of training the newest checkpoint is evaluated on those
held-out layouts, through ``wall-studio eval``'s path (virtual clock, fixed latency), giving a
learning curve (held-out task progress against training minutes), printed and drawn to a PNG.
``--policy wall act`` trains Wall-OSS and LeRobot's ACT (``policy.train.baseline``) side by side on
the same dataset with the same budget, one core each, and prints both. Ablations of the report:
``--strategy co-training | flow-only | stop-gradient`` (§5.1), ``--loss action | velocity`` (§4.2).
Without ``--steps``, a 60-step probe times this machine first (the median step of its warm half:
``--minutes 12`` on switch_pressing beside two other training runs gave 1,503 steps in 10.8 min, 0.90
of the budget, and 45.5% held out). The run then loads the action tokenizer the probe fitted (same
data, same seed) rather than fitting it again; ``--tokenizer DIR`` gives a saved one instead. A
``--root`` keeps the demos between runs (recorded once, reused when the dataset
has enough episodes; the summary then says the demo time was not spent in this run).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
HELD_OUT_SEED = 0
DEMO_SEED = 1000
PROBE_STEPS = 60


def _demos(args, data: Path) -> tuple[str, float | None]:
    from collection import record_demos

    path = data / f"{args.robot}_{args.task}"
    info = path / "meta" / "info.json"
    if info.is_file() and json.loads(info.read_text()).get("total_episodes", 0) >= args.episodes:
        print(f"demos: reusing {path} (recorded earlier; its time is not part of this run)", flush=True)
        return str(path), None
    t0 = time.perf_counter()
    out = record_demos(
        args.task,
        args.robot,
        args.episodes,
        data,
        seed=DEMO_SEED,
        image_size=(args.image_size, args.image_size),
        max_frames=args.max_frames,
        progress=False,
        vcodec="h264",
        workers=args.workers,
    )
    seconds = time.perf_counter() - t0
    print(
        f"demos: {args.episodes} episodes, {out['frames']} frames, expert progress {out['mean_progress']:.1f}% "
        f"({seconds:.0f} s)",
        flush=True,
    )
    return out["dataset"], seconds


def _train_command(policy: str, args, dataset: str, run: Path) -> list[str]:
    if policy == "act":
        cmd = [
            sys.executable,
            "-m",
            "policy.train.baseline",
            "--dataset",
            dataset,
            "--out",
            str(run),
            "--minutes",
            str(args.minutes),
            "--save-every-minutes",
            str(args.eval_every),
            "--batch-size",
            str(args.act_batch_size),
            "--seed",
            str(args.seed),
        ]
        return cmd + (["--steps", str(args.steps)] if args.steps else [])
    if args.steps:
        steps, tokenizer = args.steps, args.tokenizer
    else:
        steps = _calibrated_steps(args, dataset, run)
        tokenizer = args.tokenizer or _probe_tokenizer(run)
    # Rounded up: rounding down put the last periodic save one step before the final one (2499 and 2500),
    # and each was evaluated.
    save_every = max(1, math.ceil(steps * args.eval_every / args.minutes))
    cmd = [
        sys.executable,
        "-m",
        "policy.train",
        "--dataset",
        dataset,
        "--out",
        str(run),
        "--preset",
        args.preset,
        "--steps",
        str(steps),
        "--save-every",
        str(save_every),
        "--batch-size",
        str(args.batch_size),
        "--seed",
        str(args.seed),
        "--loss",
        args.loss,
        "--grad-share-every",
        "0",
        "--no-progress",
    ]
    cmd += _tokenizer_args(tokenizer, args)
    if args.lr:
        cmd += ["--lr", str(args.lr)]
    if args.ema_decay is not None:
        cmd += ["--ema-decay", str(args.ema_decay)]
    if args.action_stats:
        cmd += ["--action-stats", args.action_stats]
    for flag in ("action_clip", "rotation_clip"):
        if getattr(args, flag) is not None:
            cmd += ["--" + flag.replace("_", "-"), str(getattr(args, flag))]
    if args.strategy == "flow-only":
        cmd.append("--flow-only")
    elif args.strategy == "stop-gradient":
        cmd.append("--stop-gradient")
    return cmd


def _tokenizer_args(tokenizer: str | None, args) -> list[str]:
    """Load a saved tokenizer, or have the trainer fit one."""
    return ["--tokenizer", tokenizer] if tokenizer else ["--tokenizer-steps", str(args.tokenizer_steps)]


def _probe_path(run: Path) -> Path:
    return run.parent / f".{run.name}_probe"


def _probe_tokenizer(run: Path) -> str | None:
    """The calibration probe's tokenizer, fitted with the run's seed on the same data: the run need not fit it again."""
    path = _probe_path(run) / "tokenizer"
    return str(path) if path.is_dir() else None


def _calibrated_steps(args, dataset: str, run: Path) -> int:
    """Steps that fit the budget: time 60 steps of the same run on this machine, now.

    The rate is the median step time of the probe's second half: its first steps decode every demo's
    videos and build the bridge scenes for the first time (the trainer caches both), and its second
    half still holds some of those. Twelve runs' own logs (their first 60 steps are the probe's),
    switch_pressing and pot_lid_covering, one or two runs on the machine: that median would have
    used 0.79-1.04 of the budget, the mean of the same steps 0.63-0.87 (the multimodal steps, slower
    and within the run's mean, do not make up for the cold ones). A 40-minute budget thus overruns
    by two minutes at worst, within the 60-minute goal.
    """
    probe = _probe_path(run)
    cmd = [
        sys.executable,
        "-m",
        "policy.train",
        "--dataset",
        dataset,
        "--out",
        str(probe),
        "--preset",
        args.preset,
        "--steps",
        str(PROBE_STEPS),
        "--save-every",
        "1000",
        "--batch-size",
        str(args.batch_size),
        "--grad-share-every",
        "0",
        "--no-progress",
        "--seed",
        str(args.seed),
    ]
    cmd += _tokenizer_args(args.tokenizer, args)
    subprocess.run(cmd, check=True, cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL)
    rows = [json.loads(line) for line in (probe / "metrics.jsonl").read_text().splitlines()]
    warm = [r["step_s"] for r in rows[PROBE_STEPS // 2 :]]
    step_s = statistics.median(warm)
    steps = max(10, int(60 * args.minutes / step_s))
    print(
        f"calibration: {step_s:.3f} s/step (median of the probe's last {len(warm)}) -> {steps} steps in "
        f"{args.minutes:g} min",
        flush=True,
    )
    return steps


def _env() -> dict[str, str]:
    return {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "HF_HUB_OFFLINE": "1",
        "TOKENIZERS_PARALLELISM": "false",
    }


def _evaluate(checkpoint: Path, args) -> dict:
    from app.rollouts import EvalConfig, evaluate

    return evaluate(
        EvalConfig(
            checkpoint=str(checkpoint),
            tasks=(args.task,),
            episodes=args.eval_episodes,
            robot=args.robot,
            seed=HELD_OUT_SEED,
            max_steps=args.eval_steps,
            workers=0,
            latency_s=args.latency,
            horizon=args.horizon,
        )
    )


def _step_of(path: Path) -> int:
    return int(path.name.split("_")[1])


def run_loop(args, dataset: str, root: Path) -> dict[str, dict]:
    """Train every policy in ``args.policy`` (in parallel), evaluating new checkpoints as they land."""
    runs = {p: root / "runs" / f"{p}-{args.strategy}-{args.loss}-s{args.seed}" for p in args.policy}
    procs, logs, started = {}, {}, {}
    for p, run in runs.items():
        cmd = _train_command(p, args, dataset, run)
        logs[p] = (root / f"train_{p}.log").open("w")
        started[p] = time.time()
        procs[p] = subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=logs[p], stderr=subprocess.STDOUT)
        print(f"train {p}: {' '.join(cmd[1:])}", flush=True)
    curves: dict[str, list[dict]] = {p: [] for p in runs}
    seen: dict[str, set] = {p: set() for p in runs}
    while True:
        running = {p for p, proc in procs.items() if proc.poll() is None}
        for p, run in runs.items():
            for ck in sorted((run / "checkpoints").glob("step_*")):
                if ck.name in seen[p] or not (ck / "trainer.json").is_file():
                    continue
                seen[p].add(ck.name)
                minutes = (ck.stat().st_mtime - started[p]) / 60
                report = _evaluate(ck, args)
                point = {
                    "minutes": round(minutes, 2),
                    "step": _step_of(ck),
                    "progress": report["average"]["progress"],
                    "success": report["average"]["success_rate"],
                    "chunks": report["chunks"],
                    "latency_s": report["latency_s_median"],
                }
                curves[p].append(point)
                print(
                    f"  {p} step {point['step']:6d} after {minutes:5.1f} min: held-out progress "
                    f"{point['progress']:5.1f}%  success {100 * point['success']:.0f}%  chunks "
                    f"{point['chunks']['executed']}/{point['chunks']['clipped']}/{point['chunks']['rejected']} "
                    f"(exec/clip/rej)",
                    flush=True,
                )
        if not running and all(len(seen[p]) == len(list((runs[p] / "checkpoints").glob("step_*"))) for p in runs):
            break
        time.sleep(5)
    for p, proc in procs.items():
        logs[p].close()
        if proc.returncode != 0:
            tail = (root / f"train_{p}.log").read_text(errors="replace").splitlines()[-15:]
            raise SystemExit(f"training {p} failed (exit {proc.returncode}):\n" + "\n".join(tail))
    return {
        p: {"run": str(runs[p]), "curve": curves[p], "train_minutes": curves[p][-1]["minutes"] if curves[p] else 0.0}
        for p in runs
    }


def draw_curves(results: dict[str, dict], path: Path, title: str) -> Path:
    """Held-out task progress vs training minutes, one line per policy (drawn with OpenCV)."""
    import cv2
    import numpy as np

    w, h, m = 720, 420, 60
    img = np.full((h, w, 3), 255, np.uint8)
    t_max = max([p["minutes"] for r in results.values() for p in r["curve"]] + [1.0])
    to_px = lambda t, y: (int(m + (w - 2 * m) * t / t_max), int(h - m - (h - 2 * m) * y / 100))  # noqa: E731
    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    for y in range(0, 101, 20):
        cv2.putText(img, str(y), (m - 35, to_px(0, y)[1] + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        cv2.line(img, to_px(0, y), to_px(t_max, y), (225, 225, 225), 1)
    for k in range(0, int(t_max) + 1, max(1, int(t_max) // 6)):
        cv2.putText(img, str(k), (to_px(k, 0)[0] - 5, h - m + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "training minutes", (w // 2 - 70, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, f"held-out task progress (%): {title}", (m, 35), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    colours = [(200, 80, 0), (0, 120, 230), (0, 160, 0), (150, 0, 150)]
    for i, (name, r) in enumerate(results.items()):
        pts = [to_px(p["minutes"], p["progress"]) for p in r["curve"]]
        for a, b in zip(pts, pts[1:]):
            cv2.line(img, a, b, colours[i % 4], 2)
        for p in pts:
            cv2.circle(img, p, 4, colours[i % 4], -1)
        cv2.putText(img, name, (w - m - 80, m + 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colours[i % 4], 2)
    cv2.imwrite(str(path), img)
    return path


def main() -> None:
    from policy.train.config import RECIPES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="switch_pressing")
    ap.add_argument("--robot", default="aloha")
    ap.add_argument("--policy", nargs="+", choices=("wall", "act"), default=["wall"])
    ap.add_argument("--episodes", type=int, default=50, help="scripted demos (layout seeds 1000..)")
    ap.add_argument("--max-frames", type=int, default=None, help="cap per demo episode")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--workers", type=int, default=None, help="demo render processes (default: all cores)")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--minutes", type=float, default=40.0, help="training budget per policy")
    ap.add_argument("--steps", type=int, default=None, help="fixed step count instead of the calibrated budget")
    ap.add_argument("--eval-every", type=float, default=10.0, help="minutes of training between held-out evals")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--act-batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=None, help="default: the from-scratch recipe's")
    ap.add_argument(
        "--ema-decay", type=float, default=None, help="the weight average rollouts use (default: the recipe's; 0 off)"
    )
    ap.add_argument("--strategy", choices=("co-training", "flow-only", "stop-gradient"), default="co-training")
    scratch_loss = RECIPES["from-scratch"].loss
    ap.add_argument(
        "--loss", choices=("action", "velocity"), default=scratch_loss, help=f"default: the recipe's ({scratch_loss})"
    )
    ap.add_argument(
        "--action-stats",
        choices=("rows", "pooled"),
        default=None,
        help="Wall-OSS action quantiles (default: pooled)",
    )
    ap.add_argument("--action-clip", type=float, default=None, help="Wall-OSS target clamp (default: 1.5)")
    ap.add_argument(
        "--rotation-clip", type=float, default=None, help="its rotation dims alone (default: --action-clip)"
    )
    ap.add_argument("--tokenizer-steps", type=int, default=300)
    ap.add_argument("--tokenizer", default=None, help="a saved action-tokenizer folder (default: fit one on the demos)")
    ap.add_argument("--eval-episodes", type=int, default=20, help="held-out layouts (seeds 0..N-1)")
    ap.add_argument("--eval-steps", type=int, default=None, help="control ticks per rollout (default: the task's)")
    ap.add_argument("--latency", type=float, default=0.1, help="fixed policy latency of the virtual clock [s]")
    ap.add_argument(
        "--horizon", type=int, default=None, help="chunk rows kept before re-planning (default: the checkpoint's)"
    )
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--root", default=None, help="work folder (default: a temporary one); keeps demos for reuse")
    ap.add_argument("--json", default=None)
    ap.add_argument("--png", default=None, help="learning-curve image (default: ROOT/learning_curve.png)")
    ap.add_argument("--smoke", action="store_true", help="a seconds-long version: 1 demo, a few steps, 1 rollout")
    args = ap.parse_args()
    if args.smoke:
        args.episodes, args.max_frames, args.image_size, args.preset = 1, 40, 32, "debug"
        args.steps, args.minutes, args.eval_every, args.eval_episodes, args.eval_steps = 4, 1.0, 1.0, 1, 20
        args.tokenizer_steps = 5
    from sim.env_defaults import configure_environment

    configure_environment()
    import torch

    torch.set_num_threads(1)
    tmp = None if args.root else tempfile.TemporaryDirectory()
    root = Path(args.root or tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset, demo_s = _demos(args, root / "data")
    results = run_loop(args, dataset, root)
    total = time.perf_counter() - t0
    print(f"\n{'policy':8s} {'train min':>9s} {'steps':>7s} {'held-out progress':>18s} {'success':>8s}  curve")
    for p, r in results.items():
        last = r["curve"][-1]
        curve = "  ".join(f"{c['minutes']:.0f}m:{c['progress']:.0f}" for c in r["curve"])
        print(
            f"{p:8s} {r['train_minutes']:9.1f} {last['step']:7d} {last['progress']:17.1f}% "
            f"{100 * last['success']:7.0f}%  {curve}"
        )
    print(
        f"total {total / 60:.1f} min on this machine (demos {'reused' if demo_s is None else f'{demo_s / 60:.1f} min'},"
        f" {args.eval_episodes} held-out layouts, task {args.task}, {args.episodes} demos)"
    )
    png = draw_curves(
        results,
        Path(args.png or (root / "learning_curve.png" if args.root else "learning_curve.png")),
        f"{args.task}, {args.episodes} demos",
    )
    print(f"learning curve: {png}")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"args": vars(args), "results": results, "total_s": total, "demo_s": demo_s}, indent=1)
        )
    if tmp is not None and not args.root:
        tmp.cleanup()


if __name__ == "__main__":
    main()

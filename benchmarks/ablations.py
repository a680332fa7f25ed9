"""The report's ablations on this machine: training strategy (§5.1) and loss space (§4.2), several seeds each.

    .venv/bin/python benchmarks/ablations.py --root /tmp/abl --steps 1000 --seeds 0 1 2

Every variant trains the same preset on the same scripted demos (recorded once under ``ROOT/data``) for
the same number of steps, and is scored on the same held-out layouts by ``benchmarks/learn_loop.py``
(one eval at the end of its cosine schedule). Variants:

- ``co-training``: flow loss + 0.01 action-token CE + 0.01 multimodal CE, gradients not stopped (the report's);
- ``flow-only``: no action-token CE;
- ``stop-gradient``: the flow loss does not reach the VL expert (its keys/values are detached);
- ``velocity``: co-training, but the flow loss on the predicted velocity instead of the recovered action.

All runs share one action tokenizer, fitted once under ``ROOT/tokenizer_fit``. Each finished run is
kept in ``ROOT/ablations.json``; a rerun skips what is there, so an interrupted sweep resumes. Runs
go ``--parallel`` at a time, one core each (training is single-threaded).

At the recipe's full budget (``--steps 6607``, switch_pressing, 50 demos, clamp 1.5), held-out progress
on 20 / 60 layouts (the final checkpoints also scored with ``wall-studio eval --episodes 60``):

    variant         seed 0        seed 1        seed 2        mean ± sd (20 layouts)
    co-training     70.0 / 73.8   50.0 / 63.2   65.0 / 67.2   61.7 ± 10.4
    flow-only       73.5 / 76.5   67.5 / 68.2   56.5 / 63.0   65.8 ± 8.6
    stop-gradient   58.5 / 53.5   52.5 / 53.3   54.0 / 50.8   55.0 ± 3.1
    velocity        80.5 / 77.0   77.0 / 73.8   80.5 / 78.7   79.3 ± 2.0

Stopping the gradient scores lowest in the mean (55.0 against 61.7), the report's ordering: 10-20 points
lower on 60 layouts on every seed, though level with co-training's weakest seed (seed 1) on 20. Flow-only
lies within co-training's seed spread (10.4 points). The velocity loss scores highest on every seed
(+10.5 to +27 points on 20 layouts, +3.2 to +11.5 on 60): the opposite of the report's §4.2, here, from
scratch at this budget. So the from-scratch recipe now trains with it (``policy.train.config.RECIPES``);
every variant here still names its loss, so ``co-training`` remains the report's action-space loss.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from learn_loop import _env as learn_loop_env  # this folder is on sys.path when run as a script

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {  # name -> (strategy, loss)
    "co-training": ("co-training", "action"),
    "flow-only": ("flow-only", "action"),
    "stop-gradient": ("stop-gradient", "action"),
    "velocity": ("co-training", "velocity"),
}


def _learn_loop(args, variant: str, seed: int, run_root: Path, tokenizer: Path) -> dict:
    strategy, loss = VARIANTS[variant]
    out = run_root / "result.json"
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "learn_loop.py"),
        "--task",
        args.task,
        "--robot",
        args.robot,
        "--episodes",
        str(args.episodes),
        "--preset",
        args.preset,
        "--steps",
        str(args.steps),
        "--minutes",
        "1",
        "--eval-every",
        "1",
        "--eval-episodes",
        str(args.eval_episodes),
        "--latency",
        str(args.latency),
        "--tokenizer",
        str(tokenizer),
        "--strategy",
        strategy,
        "--loss",
        loss,
        "--seed",
        str(seed),
        "--root",
        str(run_root),
        "--json",
        str(out),
    ]
    if args.horizon:
        cmd += ["--horizon", str(args.horizon)]
    log = (run_root / "learn_loop.log").open("w")
    proc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    if proc.returncode != 0:
        tail = (run_root / "learn_loop.log").read_text(errors="replace").splitlines()[-10:]
        raise SystemExit(f"{variant} seed {seed} failed (exit {proc.returncode}):\n" + "\n".join(tail))
    final = json.loads(out.read_text())["results"]["wall"]["curve"][-1]
    return {
        "variant": variant,
        "seed": seed,
        "progress": final["progress"],
        "success": final["success"],
        "step": final["step"],
        "train_minutes": final["minutes"],
    }


def _record_demos(args, data: Path) -> None:
    if (data / f"{args.robot}_{args.task}" / "meta" / "info.json").is_file():
        return
    sys.path.insert(0, str(ROOT))
    from collection import record_demos

    print(f"recording {args.episodes} demos of {args.task} ...", flush=True)
    record_demos(
        args.task, args.robot, args.episodes, data, seed=1000, image_size=(64, 64), progress=True, vcodec="h264"
    )


def _fit_tokenizer(args, data: Path, root: Path) -> Path:
    """One action tokenizer for every run: the trainer's own fit (a 1-step run), on the chunks each run would fit.

    Fitting it per run cost ~3 core-minutes a run, and gave each training seed its own tokenizer.
    """
    fit = root / "tokenizer_fit"
    if not (fit / "tokenizer").is_dir():
        print("fitting the action tokenizer once ...", flush=True)
        cmd = [sys.executable, "-m", "policy.train", "--dataset", str(data / f"{args.robot}_{args.task}")]
        cmd += ["--out", str(fit), "--preset", args.preset, "--steps", "1", "--save-every", "1", "--batch-size", "2"]
        cmd += ["--grad-share-every", "0", "--no-progress", "--tokenizer-steps", str(args.tokenizer_steps)]
        subprocess.run(cmd, check=True, cwd=ROOT, env=learn_loop_env(), stdout=subprocess.DEVNULL)
    return fit / "tokenizer"


def summarize(rows: list[dict]) -> str:
    lines = [f"{'variant':14s} {'seeds':>5s} {'mean':>6s} {'std':>5s} {'min':>5s} {'max':>5s}  per seed"]
    for variant in VARIANTS:
        got = sorted((r for r in rows if r["variant"] == variant), key=lambda r: r["seed"])
        if not got:
            continue
        p = [r["progress"] for r in got]
        std = statistics.stdev(p) if len(p) > 1 else 0.0
        per = "  ".join(f"s{r['seed']}:{r['progress']:.1f}" for r in got)
        lines.append(
            f"{variant:14s} {len(p):5d} {statistics.mean(p):6.1f} {std:5.1f} {min(p):5.1f} {max(p):5.1f}  {per}"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="work folder; keeps demos and finished runs")
    ap.add_argument("--task", default="switch_pressing")
    ap.add_argument("--robot", default="aloha")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--latency", type=float, default=0.1)
    ap.add_argument("--horizon", type=int, default=None, help="chunk rows kept per plan (default: the recipe's)")
    ap.add_argument("--tokenizer-steps", type=int, default=300)
    ap.add_argument("--parallel", type=int, default=2)
    args = ap.parse_args()
    root = Path(args.root)
    data = root / "data"
    _record_demos(args, data)
    tokenizer = _fit_tokenizer(args, data, root)
    store = root / "ablations.json"
    rows = json.loads(store.read_text())["runs"] if store.is_file() else []
    done = {(r["variant"], r["seed"]) for r in rows}
    todo = [(v, s) for s in args.seeds for v in args.variants if (v, s) not in done]

    def one(job: tuple[str, int]) -> dict:
        variant, seed = job
        run_root = root / "runs" / f"{variant}-s{seed}"
        run_root.mkdir(parents=True, exist_ok=True)
        link = run_root / "data"
        if not link.exists():
            link.symlink_to(data.resolve(), target_is_directory=True)
        row = _learn_loop(args, variant, seed, run_root, tokenizer)
        print(
            f"{variant:14s} seed {seed}: held-out progress {row['progress']:5.1f}%  "
            f"({row['train_minutes']:.1f} train min)",
            flush=True,
        )
        return row

    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        for future in as_completed([pool.submit(one, job) for job in todo]):
            rows.append(future.result())
            store.write_text(json.dumps({"args": vars(args), "runs": rows}, indent=1))
    print(
        f"\n{args.task}, {args.episodes} demos, {args.steps} steps, {args.eval_episodes} held-out layouts, "
        f"latency {args.latency} s, horizon {args.horizon or 'from the recipe'}"
    )
    print(summarize(rows))


if __name__ == "__main__":
    main()

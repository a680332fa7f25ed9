"""The whole loop on CPU: scripted demos -> fine-tune the debug preset -> rubric-scored rollouts.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/learn_loop.py                      # small defaults
    .venv/bin/python benchmarks/learn_loop.py --episodes 50 --steps 2000 --eval-episodes 20
    .venv/bin/python benchmarks/learn_loop.py --strategy flow-only --loss velocity  # ablations

Ablation switches follow the report: ``--strategy co-training | flow-only | stop-gradient`` (§4.1)
and ``--loss action | velocity`` (§4.2). Prints the demos' and the policy's task progress and the
wall time of each stage; ``--json`` writes the evaluation report. The defaults only show that the
loop runs end to end; a debug model trained for a few hundred steps is not expected to solve a task.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="block_sorting")
    ap.add_argument("--robot", default="aloha")
    ap.add_argument("--episodes", type=int, default=4, help="scripted demos to record (the report-style run: 50)")
    ap.add_argument("--max-frames", type=int, default=150, help="cap per demo episode")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20, help="fine-tuning steps (the fixed budget)")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--strategy", choices=("co-training", "flow-only", "stop-gradient"), default="co-training")
    ap.add_argument("--loss", choices=("action", "velocity"), default="action")
    ap.add_argument("--tokenizer-steps", type=int, default=20)
    ap.add_argument("--eval-episodes", type=int, default=2, help="rollouts to score (the report-style run: 20)")
    ap.add_argument("--eval-steps", type=int, default=90, help="control ticks per rollout (default: 3 s)")
    ap.add_argument("--workers", type=int, default=None, help="evaluation processes (default: min(cores, episodes))")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--root", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import torch

    from app.eval import EvalConfig, evaluate, format_table, write_report
    from collection import record_demos
    from policy.train.config import TrainConfig
    from policy.train.trainer import train

    torch.set_num_threads(1)
    tmp = None if args.root else tempfile.TemporaryDirectory()
    root = Path(args.root or tmp.name)
    t0 = time.perf_counter()
    demos = record_demos(args.task, args.robot, args.episodes, root / "data", seed=1000 + args.seed,
                         image_size=(args.image_size, args.image_size), max_frames=args.max_frames, progress=False,
                         vcodec="h264")
    t1 = time.perf_counter()
    print(f"demos: {args.episodes} episodes, {demos['frames']} frames, expert progress {demos['mean_progress']:.1f}%"
          f"  ({t1 - t0:.1f} s)", flush=True)
    run = root / "runs" / f"{args.strategy}-{args.loss}"
    cfg = TrainConfig(datasets=(demos["dataset"],), out=str(run), preset="debug", steps=args.steps,
                      save_every=args.steps, batch_size=args.batch_size, seed=args.seed, loss=args.loss,
                      flow_only=args.strategy == "flow-only", stop_gradient=args.strategy == "stop-gradient",
                      tokenizer_steps=args.tokenizer_steps, grad_share_every=0, device="cpu")
    summary = train(cfg, progress=False)
    t2 = time.perf_counter()
    print(f"train: {args.steps} steps ({args.strategy}, {args.loss} loss)  ({t2 - t1:.1f} s)  "
          f"{json.dumps({k: v for k, v in summary.items() if isinstance(v, (int, float))})}", flush=True)
    report = evaluate(EvalConfig(checkpoint=str(run), tasks=(args.task,), episodes=args.eval_episodes, robot=args.robot,
                                 seed=args.seed, image_size=(args.image_size, args.image_size),
                                 max_steps=args.eval_steps, workers=args.workers))
    t3 = time.perf_counter()
    print(format_table(report))
    print(f"eval: {args.eval_episodes} rollouts  ({t3 - t2:.1f} s); median chunk latency "
          f"{report['latency_s_median'] or 0:.3f} s; total {t3 - t0:.1f} s")
    if args.json:
        write_report(report, args.json)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()

"""Training throughput of the debug preset on the CPU, and optimizer overhead ratios.

1. The real trainer (``policy.train.Trainer``) on a tiny recorded dataset: per step, the time to
   build the batch (video decode + sequence building + action tokenizer), forward+backward and the
   optimizer (sync + clip + Muon/AdamW step + schedule); samples/s = batch / whole step. Medians.
2. Optimizer overhead = optimizer time / fwd+bwd time, for AdamW, Muon and DMuon: on the debug
   WallOSS's own parameter split (AdamW-only vs the report's Muon + AdamW), and on
   ``benchmarks/optim_overhead.py``'s linear stack for the 2-rank runtimes (replicated Muon, DMuon),
   whose functions are reused here.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/train_speed.py [--steps 20 --batch-size 4 --dataset DIR]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from sim.env_defaults import configure_environment  # noqa: E402

configure_environment()  # before anything imports mujoco, huggingface_hub or tokenizers

import torch  # noqa: E402


def record_tiny(root: Path) -> Path:
    from collection import record_demos

    record_demos(
        task="block_sorting",
        robot="aloha",
        episodes=1,
        root=root,
        image_size=(32, 32),
        max_frames=24,
        progress=False,
        fps=10,
    )
    return root / "aloha_block_sorting"


def trainer_steps(dataset: Path, out: Path, steps: int, batch_size: int, muon: bool) -> dict[str, list[float]]:
    from policy.train.config import TrainConfig
    from policy.train.trainer import Trainer

    config = TrainConfig(
        datasets=(str(dataset),),
        out=str(out),
        preset="debug",
        steps=steps + 2,
        batch_size=batch_size,
        tokenizer_steps=20,
        mm_ratio=0.0,
        grad_share_every=0,
        save_every=10_000,
    )
    trainer = Trainer(config, progress=False)
    if not muon:  # everything on AdamW: the baseline of the overhead ratio
        from policy.train.optim import OptimConfig, build_optimizer

        params = [p for p in trainer.model.parameters() if p.requires_grad]
        trainer.optimizer = build_optimizer([], [{"params": params, "fused": True}], OptimConfig(lr=config.lr))
    times: dict[str, list[float]] = {"data": [], "fb": [], "optim": [], "step": []}
    try:
        for it in range(steps + 2):
            t0 = time.perf_counter()
            batch = next(trainer.stream)
            t1 = time.perf_counter()
            trainer.model.compute_loss(batch)["loss"].backward()
            t2 = time.perf_counter()
            trainer.optimizer.sync_gradients()
            trainer.optimizer.clip_grad_norm_(1.0)
            trainer.optimizer.step()
            trainer.optimizer.zero_grad()
            t3 = time.perf_counter()
            if it >= 2:  # warm-up
                for key, value in zip(times, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
                    times[key].append(value)
    finally:
        trainer.close()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--dataset", type=Path, default=None, help="a recorded dataset (default: record a tiny one)")
    parser.add_argument("--skip-distributed", action="store_true", help="no 2-rank optimizer runs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dataset = args.dataset or record_tiny(tmp / "data")
        med = lambda xs: statistics.median(xs) * 1e3  # noqa: E731 - ms
        print(f"debug preset, CPU, {torch.get_num_threads()} thread(s), batch {args.batch_size}, {args.steps} steps")
        rows = {}
        for name, muon in (("Muon + AdamW (report)", True), ("AdamW only", False)):
            t = trainer_steps(dataset, tmp / f"run_{muon}", args.steps, args.batch_size, muon)
            rows[name] = t
        print(
            f"{'optimizer':24s} {'data':>8s} {'fwd+bwd':>8s} {'optim':>8s} {'step':>8s} {'samples/s':>10s} {'optim/fb':>9s}"
        )
        for name, t in rows.items():
            m = {k: med(v) for k, v in t.items()}
            print(
                f"{name:24s} {m['data']:8.1f} {m['fb']:8.1f} {m['optim']:8.1f} {m['step']:8.1f} "
                f"{args.batch_size / (m['step'] / 1e3):10.2f} {m['optim'] / m['fb']:9.3f}"
            )
    if args.skip_distributed:
        return
    import optim_overhead as oo  # benchmarks/optim_overhead.py

    stack = argparse.Namespace(dim=256, layers=4, tokens=512, iters=10, warmup=2)
    torch.set_num_threads(1)
    print("\nlinear stack (benchmarks/optim_overhead.py): optim / fwd+bwd, medians")
    for name, times in (
        ("AdamW (1 proc)", oo.run("adamw", stack)),
        ("Muon (1 proc)", oo.run("muon", stack)),
        ("replicated Muon (2 ranks)", oo.distributed("replicated", stack)),
        ("DMuon (2 ranks)", oo.distributed("dmuon", stack)),
    ):
        fb, opt = statistics.median(times["fb"]), statistics.median(times["optim"])
        print(f"{name:27s} fwd+bwd {fb * 1e3:7.1f} ms  optim {opt * 1e3:7.1f} ms  ratio {opt / fb:6.3f}")


if __name__ == "__main__":
    main()

"""The execution-path oracles over every task and robot: what chunking, latency and smoothing cost.

    .venv/bin/python benchmarks/oracles.py --seeds 10                      # expert oracle, the full sweep
    .venv/bin/python benchmarks/oracles.py --tasks switch_pressing --seeds 2
    .venv/bin/python benchmarks/oracles.py --replay DATASET --seeds 10     # dataset-replay oracle

The expert oracle answers each request with the scripted expert's own targets for the next second
(planned on a copy of the sim) through exactly the path a checkpoint uses in ``wall-studio eval``:
thread policy source, virtual clock, latency skipping, ruckig streaming (or raw rows), safety
checks, controller. Each condition (smoothed / raw x latency 0 / 0.1 s) prints the oracle's task
progress against the expert acting directly on the same seeds, and the chunks executed / clipped /
rejected. The goal: >= 0.95 of the expert's progress everywhere, and no rejected chunk.

Measured (10 seeds, all 28 tasks on every robot they support, the four conditions: 164 rows): no
chunk of 31,163 rejected or clipped, and 159 rows at >= 0.95 of the expert. The five below came
from two tasks, both since fixed; every row of the two is now at 1.000:
- table_setting smoothed at 0.1 s, 0.76: 6 of 10 hem grasps pressed the fingertips into the table,
  and whether the bar snapped into the fingers turned on 0.4 mm of setpoint. The grasp now closes
  6 mm higher (30 seeds at 0.1 s, 10 at 0).
- table_wiping, 0.88-0.94: spots were missed while the cloth glided 0.1 mm over the table, since
  MuJoCo lists a contact only on penetration; the rubric now asks for the cloth's lowest corner
  within the contact tolerance (30 seeds, all four conditions).
A sweep in one process (``--workers 0``) used to grow ~25 MB an episode, until one was OOM-killed at
21 GB: a process-wide cache in ``sim.tasks.predicates`` held every env's MjModel. It is keyed weakly
now; 24 pot_lid episodes in one process peak at the same 1.1 GB as 12 (they grew 30 MB an episode).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _conditions(args) -> list[tuple[bool, float]]:
    return [(smooth, lat) for smooth in (True, False) for lat in args.latencies]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=None, help="default: every task")
    ap.add_argument("--robots", nargs="*", default=None, help="default: every robot each task supports")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--latencies", type=float, nargs="*", default=[0.0, 0.1])
    ap.add_argument("--image-size", type=int, default=32, help="the oracle ignores images; small is cheap")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--replay", default=None, metavar="DATASET", help="run the dataset-replay oracle instead")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from sim.env_defaults import configure_environment

    configure_environment()

    import sim
    from app.rollouts import EvalConfig, evaluate

    rows, reports = [], []
    if args.replay:
        combos = [(None, None)]
    else:
        tasks = args.tasks or sim.task_names()
        combos = [(t, r) for t in tasks for r in (args.robots or sim.get_task(t).robots) if r in sim.get_task(t).robots]
    t0 = time.perf_counter()
    for task, robot in combos:
        for smooth, lat in _conditions(args):
            cfg = EvalConfig(
                checkpoint=None,
                tasks=(task,) if task else (),
                episodes=args.seeds,
                robot=robot or "aloha",
                seed=args.seed,
                image_size=(args.image_size, args.image_size),
                workers=args.workers,
                smooth=smooth,
                latency_s=lat,
                oracle="replay" if args.replay else "expert",
                dataset=args.replay,
            )
            rep = evaluate(cfg)
            reports.append(rep)
            for name, t in rep["tasks"].items():
                ref = t.get("reference_progress") or 0.0
                row = {
                    "task": name,
                    "robot": robot or t["episodes"][0]["robot"],
                    "smooth": smooth,
                    "latency": lat,
                    "progress": t["progress"],
                    "reference": ref,
                    "ratio": t["progress"] / ref if ref else None,
                    **t["chunks"],
                }
                rows.append(row)
                ratio = f"{row['ratio']:.3f}" if row["ratio"] is not None else "  -  "
                print(
                    f"{name:22s} {row['robot']:13s} {'smooth' if smooth else 'raw   '} latency {lat:.2f}s  "
                    f"oracle {t['progress']:6.1f}  reference {ref:6.1f}  ratio {ratio}  chunks "
                    f"{t['chunks']['executed']}/{t['chunks']['clipped']}/{t['chunks']['rejected']} "
                    f"(exec/clip/rej)",
                    flush=True,
                )
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    print(f"\n{len(rows)} task x robot x condition rows, {args.seeds} seeds each, {time.perf_counter() - t0:.0f} s")
    if ratios:
        print(
            f"ratio to reference: min {min(ratios):.3f}  mean {sum(ratios) / len(ratios):.3f}; "
            f"rows below 0.95: {sum(r < 0.95 for r in ratios)}; rejected chunks: {sum(r['rejected'] for r in rows)}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "reports": reports}, indent=1))


if __name__ == "__main__":
    main()

"""How far a replayed demo's commanded targets drift from the targets the demo recorded, tick by tick.

The dataset-replay oracle (``wall-studio eval --oracle replay``) returns a recorded episode's training
chunks, relative to the end-effector pose measured at each request. Once that pose differs from the
demo's at one request, every later chunk is anchored on it, so an offset persists in open loop. This
prints, every ``--every`` ticks, each arm's distance between the commanded and the recorded target
(mm), the gripper targets, and where the rubric scored.

Measured (pot_lid_covering, 112², seed 1000): with training targets clipped at the action quantiles,
raw rows at one tick of latency lifted the right arm ~31 mm short while the lid was carried, an offset
that then stayed (progress 50%). Unclipped, raw rows stay within 0.8 mm at latencies 0 and one tick
(100%). Smoothed at latency 0, the path aims one row ahead and leads the demo by a tick; re-plans
anchor on that lead and the lid is dropped (50%). Aiming at the tick's own row, the same episode
covers the pot (100%), but trained policies scored lower so (``sim.chunk_executor`` keeps the lead
and says by how much). (Training clamps targets at the quantiles again: trained policies learned
more so, ``policy.data.pipeline.ACTION_CLIP``.)

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/replay_drift.py --dataset DIR [--episode 0]
[--latency 0.034] [--raw] [--every 6]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def trace(dataset: str, episode: int, latency: float, smooth: bool) -> tuple[list[tuple], list, float, int]:
    """Per tick (frame, (2,) target offsets in mm, (2,) commanded and (2,) recorded grippers); the
    rubric events, the progress reached and the demo's length."""
    import sim
    from app.rollouts.engine import Rollout, RolloutConfig
    from app.rollouts.oracles import ReplayOracle, replay_episodes
    from app.rollouts.policy_worker import ThreadPolicy
    from sim import action_space as A

    tset, rows = replay_episodes(dataset)
    if not 0 <= episode < len(rows):
        raise SystemExit(f"episode {episode} is not in {dataset} (it has {len(rows)})")
    row, traj = rows[episode], tset.trajectory(episode)
    env = sim.make_env(row["robot"], row["task"], seed=row["seed"], fps=tset.sources[0].fps, image_size=(32, 32))
    ticks, events = [], []

    def on_frame(_, target) -> None:
        k = min(env.frame, len(traj.target_pos) - 1)  # past the demo's end the replay holds its last chunk
        pos = np.stack([target.arms[a].pos for a in A.ARMS])  # (2, 3)
        off = np.linalg.norm(pos - traj.target_pos[k], axis=1) * 1e3
        ticks.append((env.frame, off, [target.arms[a].gripper for a in A.ARMS], traj.gripper[k]))

    def on_tick(out: dict) -> None:
        events.extend((e.key, e.frame) for e in out["rubric_events"])

    policy = ThreadPolicy(ReplayOracle(tset, episode, env))
    try:
        cfg = RolloutConfig(clock="virtual", smooth=smooth, latency_s=latency)
        Rollout(env, policy, cfg, on_frame=on_frame).run(on_tick=on_tick)
        return ticks, events, float(env.rubric.progress), len(traj.target_pos)
    finally:
        policy.close()
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--latency", type=float, default=0.0)
    ap.add_argument("--raw", action="store_true", help="execute chunk rows raw, without ruckig smoothing")
    ap.add_argument("--every", type=int, default=6, help="print every N-th tick")
    args = ap.parse_args()
    from sim.env_defaults import configure_environment

    configure_environment()
    ticks, events, progress, length = trace(args.dataset, args.episode, args.latency, not args.raw)
    print("frame  offset mm (left right)  gripper commanded / recorded")
    for frame, off, grip, rec in ticks[:: max(1, args.every)]:
        print(f"{frame:5d}  {off[0]:7.1f} {off[1]:7.1f}       {np.round(grip, 2)} / {np.round(rec, 2)}")
    within = [t for t in ticks if t[0] < length]
    if within:
        worst = max(within, key=lambda t: t[1].max())
        print(f"largest offset while the demo lasts ({length} frames): {worst[1].max():.1f} mm at frame {worst[0]}")
    print(f"rubric: {', '.join(f'{k} @ {f}' for k, f in events) or 'nothing scored'}; progress {progress:.1f}%")


if __name__ == "__main__":
    main()

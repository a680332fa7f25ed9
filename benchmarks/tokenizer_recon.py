"""Action tokenizer benchmark: brief RVQ training and a FAST fit on synthetic smooth chunks.

Prints held-out reconstruction MSE per RVQ depth and for FAST (also FAST cut to the RVQ's token
budget), tokens per chunk, and median encode/decode times (batch of 64 and single chunk).

  python benchmarks/tokenizer_recon.py                # small preset, 600 steps, H=30
  python benchmarks/tokenizer_recon.py --preset base --steps 2000 --threads 2
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from policy.tokenizer import (
    FASTTokenizer,
    make_config,
    reconstruction_error,
    reconstruction_error_by_depth,
    smooth_chunks,
    train_rvq,
)


def median_ms(fn: Callable[[], object], repeats: int = 20) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def timings(tok, val: dict[str, np.ndarray], with_state: bool) -> str:
    parts = []
    for b in (64, 1):
        a, m = torch.from_numpy(val["actions"][:b]), torch.from_numpy(val["dof_mask"][:b])
        s = torch.from_numpy(val["state"][:b]) if with_state else None
        codes = tok.encode(a, m, s)
        enc = median_ms(lambda: tok.encode(a, m, s))
        dec = median_ms(lambda: tok.decode(codes, s, horizon=a.shape[1]))
        parts.append(f"B={b}: encode {enc:.2f} ms, decode {dec:.2f} ms")
    return "; ".join(parts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--n", type=int, default=2048, help="synthetic chunks (10%% held out)")
    p.add_argument("--horizon", type=int, default=30)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--fast-vocab", type=int, default=1024)
    p.add_argument("--fast-scale", type=float, default=10.0)
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    data = smooth_chunks(args.n, horizon=args.horizon, state_dim=8, visual_dim=32, seed=0)
    n_val = max(1, args.n // 10)
    train = {k: v[n_val:] for k, v in data.items()}
    val = {k: v[:n_val] for k, v in data.items()}
    signal = float((val["actions"] ** 2).sum() / (val["dof_mask"].sum() * args.horizon))
    print(f"synthetic chunks: {args.n} (held out {n_val}), H={args.horizon}, active-DoF signal power {signal:.4f}")

    config = make_config(args.preset, horizon=args.horizon, state_dim=8, visual_dim=32, next_obs_dim=8)
    t0 = time.perf_counter()
    rvq, history = train_rvq(
        train["actions"],
        train["state"],
        train["visual"],
        args.steps,
        dof_mask=train["dof_mask"],
        next_obs=train["next_obs"],
        config=config,
        lr=args.lr,
        progress=False,
    )
    train_s = time.perf_counter() - t0
    last = {k: statistics.mean(h[k] for h in history[-20:]) for k in history[-1]}
    print(
        f"RVQ ({args.preset}: {config.num_levels} levels x {config.codebook_size} codes, {config.num_queries} "
        f"queries) trained {args.steps} steps in {train_s:.1f} s; final losses "
        + ", ".join(f"{k} {v:.4f}" for k, v in last.items())
    )
    by_depth = reconstruction_error_by_depth(rvq, val["actions"], val["dof_mask"], val["state"])
    for d, err in enumerate(by_depth, 1):
        tokens = d * config.num_queries
        print(f"  RVQ depth {d}: held-out MSE {err:.5f} ({err / signal:.1%} of signal), {tokens} tokens")
    print(f"  RVQ tokens per chunk: {rvq.num_tokens}; vocab {rvq.vocab_size}; {timings(rvq, val, True)}")

    t0 = time.perf_counter()
    fast = FASTTokenizer.fit(train["actions"], train["dof_mask"], vocab_size=args.fast_vocab, scale=args.fast_scale)
    fit_s = time.perf_counter() - t0
    tokens = fast.tokens_per_chunk(val["actions"], val["dof_mask"])
    err = reconstruction_error(fast, val["actions"], val["dof_mask"])
    print(
        f"FAST (scale {args.fast_scale}, BPE vocab {fast.vocab_size}) fitted in {fit_s:.1f} s: held-out MSE "
        f"{err:.6f}; tokens per chunk mean {tokens.mean():.1f}, max {tokens.max()} (raw symbols "
        f"{args.horizon * 26}); {timings(fast, val, False)}"
    )
    budget = FASTTokenizer.fit(
        train["actions"],
        train["dof_mask"],
        vocab_size=args.fast_vocab,
        scale=args.fast_scale,
        max_tokens=rvq.num_tokens,
    )
    err_budget = reconstruction_error(budget, val["actions"], val["dof_mask"])
    print(
        f"FAST cut to the RVQ's {rvq.num_tokens} tokens: held-out MSE {err_budget:.5f} "
        f"({err_budget / signal:.1%} of signal)"
    )


if __name__ == "__main__":
    main()

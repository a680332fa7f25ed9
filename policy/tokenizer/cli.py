"""Command line: ``python -m policy.tokenizer`` fits an action tokenizer (``train_rvq`` in ``training.py`` is
the Python API).

Data format (until dataset loading lands, the entry point reads one ``.npz``):

  ``actions``  (N, H, 26) float  normalised delta-action chunks (required)
  ``dof_mask`` (N, 26)    bool   active DoFs per chunk (optional: all active)
  ``state``    (N, S)     float  proprioceptive state at the chunk's first frame (optional)
  ``visual``   (N, D)     float  VLM visual feature of that frame, for visual-action alignment (optional)
  ``next_obs`` (N, F)     float  observation after the chunk (e.g. the state at frame t+H), for
                                 next-frame prediction (optional)

Example::

  python -m policy.tokenizer --data chunks.npz --out runs/tok --steps 2000 --preset base
  python -m policy.tokenizer --data chunks.npz --out runs/fast --tokenizer fast --vocab-size 1024

10% of the chunks (at least one) are held out; the reconstruction MSE per RVQ depth on them is
printed and written with the loss history to ``DIR/train_report.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.errors import PolicyError
from policy.tokenizer.base import ACTION_DIM
from policy.tokenizer.fast import FASTTokenizer
from policy.tokenizer.metrics import reconstruction_error, reconstruction_error_by_depth
from policy.tokenizer.training import train_rvq
from policy.tokenizer.vision_aligned import make_config

NPZ_KEYS = ("actions", "dof_mask", "state", "visual", "next_obs")
Arrays = dict[str, np.ndarray]


def load_npz(path: str | Path) -> Arrays:
    """Read the documented arrays from an .npz (no pickled objects allowed)."""
    path = Path(path)
    if path.suffix != ".npz" or not path.is_file():
        raise PolicyError(
            f"--data must be an existing .npz file with arrays {list(NPZ_KEYS)}, got {str(path)!r} "
            "(LeRobot dataset input is not supported by this entry point yet)"
        )
    with np.load(path, allow_pickle=False) as data:
        if "actions" not in data:
            raise PolicyError(f"{path} has no 'actions' array; found {sorted(data.files)}, expected {list(NPZ_KEYS)}")
        arrays = {k: data[k] for k in NPZ_KEYS if k in data}
    if "dof_mask" not in arrays:
        arrays["dof_mask"] = np.ones((arrays["actions"].shape[0], ACTION_DIM), dtype=bool)
    return arrays


def split(arrays: Arrays, val_frac: float, seed: int) -> tuple[Arrays, Arrays]:
    if not 0.0 < val_frac < 1.0:
        raise PolicyError(f"--val-frac must be in (0, 1), got {val_frac}")
    n = arrays["actions"].shape[0]
    if n < 2:
        raise PolicyError(f"need at least 2 chunks to hold one out, got {n}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(val_frac * n)))
    val, train = order[:n_val], order[n_val:]
    return {k: v[train] for k, v in arrays.items()}, {k: v[val] for k, v in arrays.items()}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m policy.tokenizer", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data", required=True, help=".npz with actions, dof_mask, state, visual, next_obs")
    p.add_argument("--out", required=True, help="folder to save the tokenizer into")
    p.add_argument("--tokenizer", choices=("rvq", "fast"), default="rvq")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--preset", default="base", help="RVQ preset: base, small, tiny")
    p.add_argument("--levels", type=int, help="RVQ levels (overrides the preset)")
    p.add_argument("--codebook-size", type=int, help="codes per RVQ level (overrides the preset)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, help="torch CPU threads (1 is fastest for small models on a busy machine)")
    p.add_argument("--val-frac", type=float, default=0.1)
    p.add_argument("--vocab-size", type=int, default=1024, help="FAST BPE vocabulary size")
    p.add_argument("--scale", type=float, default=10.0, help="FAST DCT quantisation scale")
    return p


def _train_rvq_cli(args: argparse.Namespace, train: Arrays, val: Arrays) -> dict[str, Any]:
    overrides = {k: v for k, v in (("num_levels", args.levels), ("codebook_size", args.codebook_size)) if v is not None}
    dims = {
        "state_dim": train["state"].shape[1] if "state" in train else 0,
        "visual_dim": train["visual"].shape[1] if "visual" in train else 0,
        "next_obs_dim": train["next_obs"].shape[1] if "next_obs" in train else 0,
    }
    config = make_config(args.preset, horizon=train["actions"].shape[1], **dims, **overrides)
    tok, history = train_rvq(
        train["actions"],
        train.get("state"),
        train.get("visual"),
        args.steps,
        dof_mask=train["dof_mask"],
        next_obs=train.get("next_obs"),
        config=config,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
    )
    tok.save(args.out)
    by_depth = reconstruction_error_by_depth(tok.cpu(), val["actions"], val["dof_mask"], val.get("state"))
    for d, err in enumerate(by_depth, 1):
        print(f"held-out reconstruction MSE, RVQ depth {d}/{len(by_depth)}: {err:.6f}")
    return {"recon_mse_by_depth": by_depth, "history": history}


def _fit_fast_cli(args: argparse.Namespace, train: Arrays, val: Arrays) -> dict[str, Any]:
    tok = FASTTokenizer.fit(train["actions"], train["dof_mask"], vocab_size=args.vocab_size, scale=args.scale)
    tok.save(args.out)
    err = reconstruction_error(tok, val["actions"], val["dof_mask"])
    tokens = float(tok.tokens_per_chunk(val["actions"], val["dof_mask"]).mean())
    print(f"held-out reconstruction MSE, FAST: {err:.6f}; tokens per chunk: {tokens:.1f} (row width {tok.num_tokens})")
    return {"recon_mse": err, "tokens_per_chunk": tokens}


def main(argv: list[str] | None = None) -> int:
    from sim.env_defaults import configure_environment

    configure_environment()
    args = _parser().parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    try:
        train, val = split(load_npz(args.data), args.val_frac, args.seed)
        report = (_train_rvq_cli if args.tokenizer == "rvq" else _fit_fast_cli)(args, train, val)
    except PolicyError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    (Path(args.out) / "train_report.json").write_text(json.dumps(report))
    print(f"saved {args.tokenizer} tokenizer to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

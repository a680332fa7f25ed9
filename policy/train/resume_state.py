"""Resume state: everything a training run needs to continue (model, optimizer, schedulers, RNG, data
position, statistics, tokenizer), one folder per save, written atomically, plus a ``latest`` pointer.

    RUN_DIR/
      latest                        text: "checkpoints/step_000100"
      checkpoints/step_000100/
        model/                      config.json + model.safetensors (WallOSS.save_pretrained)
        ema/                        with --ema-decay: the averaged weights, which inference loads
        trainer.json                step, world size, the run's TrainConfig, file index
        optimizer_rank{r}.{safetensors,json}   TrainOptimizer state (policy.train.state_io)
        scheduler.{safetensors,json}           the LambdaLR states
        rng_rank{r}.{safetensors,json}         torch (CPU + CUDA) as tensors, numpy/python as JSON
        data_rank{r}.json           data-sampler position (the pipeline's state_dict)
        norm_stats.json             normalisation statistics
        tokenizer/                  the action tokenizer (its own save format)

A save goes to ``checkpoints/.tmp_step_000100`` and is renamed into place only once every rank
has written its files; ``latest`` is then replaced with ``os.replace``. A kill -9 at any point
leaves the previous checkpoint and pointer intact (a stale tmp folder is removed by the next
save). Only safetensors and JSON are read back.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.errors import PolicyError
from policy.train.state_io import load_state, save_state

CHECKPOINTS = "checkpoints"
LATEST = "latest"
TRAINER_FILE = "trainer.json"
EMA_DIR = "ema"
FORMAT = "wall-oss-train-checkpoint/1"


def step_name(step: int) -> str:
    return f"step_{step:06d}"


# -- RNG ------------------------------------------------------------------------------------------


def rng_state() -> dict[str, Any]:
    """Every global RNG the step reads: tensors for torch, JSON-able lists for numpy and python."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": np_state[0],
            "key": np_state[1].tolist(),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"].to(torch.uint8))
    n = state["numpy"]
    np.random.set_state(
        (n["name"], np.asarray(n["key"], dtype=np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"].to(torch.uint8))


# -- atomic file helpers --------------------------------------------------------------------------


def write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    if not path.is_file():
        raise PolicyError(f"checkpoint file {path} does not exist")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{path} is not valid JSON: {exc}") from exc


def _fsync_tree(root: Path) -> None:
    """Flush every file of a finished save to disk before it is renamed into place."""
    for path in sorted(root.rglob("*")):
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


# -- saving ---------------------------------------------------------------------------------------


@dataclass
class SavePlan:
    """Where one save goes: ranks write into ``tmp``; rank 0 renames it to ``final``."""

    run_dir: Path
    step: int

    @property
    def final(self) -> Path:
        return self.run_dir / CHECKPOINTS / step_name(self.step)

    @property
    def tmp(self) -> Path:
        return self.run_dir / CHECKPOINTS / f".tmp_{step_name(self.step)}"

    def prepare(self) -> None:
        """Rank 0, before any rank writes: a fresh tmp folder (removing one a killed save left)."""
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir(parents=True)

    def commit(self) -> Path:
        """Rank 0, after every rank wrote: rename into place, then repoint ``latest``."""
        _fsync_tree(self.tmp)
        if self.final.exists():  # re-saving a step (a resumed run redoing it): swap, then drop the old
            old = self.final.with_name(f".old_{self.final.name}")
            if old.exists():
                shutil.rmtree(old)
            os.rename(self.final, old)
            os.rename(self.tmp, self.final)
            shutil.rmtree(old)
        else:
            os.rename(self.tmp, self.final)
        pointer = self.run_dir / LATEST
        tmp = pointer.with_name(LATEST + ".tmp")
        tmp.write_text(f"{CHECKPOINTS}/{self.final.name}\n")
        os.replace(tmp, pointer)
        return self.final


def save_rank_files(directory: Path, rank: int, optimizer_state: dict[str, Any], data_state: dict[str, Any]) -> None:
    """This rank's shard: optimizer state (DMuon keeps only owned matrices per rank), RNG, data position."""
    save_state(optimizer_state, directory / f"optimizer_rank{rank}")
    save_state(rng_state(), directory / f"rng_rank{rank}")
    write_json(directory / f"data_rank{rank}.json", data_state)


def save_main_files(
    directory: Path,
    step: int,
    world_size: int,
    save_model: Callable[[Path], Any],
    schedulers: list[torch.optim.lr_scheduler.LRScheduler],
    train_config: dict[str, Any],
    save_stats: Callable[[Path], Any] | None,
    save_tokenizer: Callable[[Path], Any] | None,
    data_contract: dict[str, Any] | None = None,
    save_averaged: Callable[[Path], Any] | None = None,
) -> None:
    """Rank 0's part: model, schedulers, stats, tokenizer and, last, ``trainer.json``.

    ``data_contract`` (``TrainingSet.contract``) is what inference must reproduce from training.
    ``save_averaged`` writes the weights' moving average: ``model`` then names it, the weights
    inference loads, and ``train_model`` the trained weights a resume continues from.
    """
    save_model(directory / "model")
    if save_averaged is not None:
        save_averaged(directory / EMA_DIR)
    save_state([s.state_dict() for s in schedulers], directory / "scheduler")
    if save_stats is not None:
        save_stats(directory / "norm_stats.json")
    if save_tokenizer is not None:
        save_tokenizer(directory / "tokenizer")
    write_json(
        directory / TRAINER_FILE,
        {
            "format": FORMAT,
            "step": step,
            "world_size": world_size,
            "train_config": train_config,
            "model": EMA_DIR if save_averaged is not None else "model",
            "train_model": "model",
            "norm_stats": "norm_stats.json" if save_stats is not None else None,
            "tokenizer": "tokenizer" if save_tokenizer is not None else None,
            "data_contract": data_contract,
        },
    )


# -- loading --------------------------------------------------------------------------------------


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Completed checkpoint folders, oldest first (tmp folders are never listed)."""
    root = Path(run_dir) / CHECKPOINTS
    if not root.is_dir():
        return []
    done = [p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_") and (p / TRAINER_FILE).is_file()]
    return sorted(done, key=lambda p: p.name)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The folder ``latest`` names, or the newest complete one if the pointer is missing or stale."""
    run_dir = Path(run_dir)
    pointer = run_dir / LATEST
    if pointer.is_file():
        rel = pointer.read_text().strip()
        target = (run_dir / rel).resolve()
        if target.is_relative_to(run_dir.resolve()) and (target / TRAINER_FILE).is_file():
            return target
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


@dataclass
class LoadedCheckpoint:
    directory: Path
    meta: dict[str, Any]

    @property
    def step(self) -> int:
        return int(self.meta["step"])

    @property
    def model_dir(self) -> Path:
        """The trained weights a resume continues from (not their moving average)."""
        return self.directory / self.meta.get("train_model", self.meta["model"])

    @property
    def averaged_dir(self) -> Path | None:
        """The moving average of the weights, if the run kept one."""
        path = self.directory / EMA_DIR
        return path if self.meta["model"] == EMA_DIR and path.is_dir() else None

    @property
    def tokenizer_dir(self) -> Path | None:
        return self.directory / self.meta["tokenizer"] if self.meta.get("tokenizer") else None

    @property
    def stats_path(self) -> Path | None:
        name = self.meta.get("norm_stats")
        return self.directory / name if name else None

    def optimizer_state(self, rank: int, device: torch.device | str = "cpu") -> dict[str, Any]:
        return load_state(self.directory / f"optimizer_rank{rank}", device)

    def scheduler_states(self) -> list[dict[str, Any]]:
        return load_state(self.directory / "scheduler")

    def rng_state(self, rank: int) -> dict[str, Any]:
        return load_state(self.directory / f"rng_rank{rank}")

    def data_state(self, rank: int) -> dict[str, Any]:
        return read_json(self.directory / f"data_rank{rank}.json")


def open_checkpoint(directory: str | Path, world_size: int | None = None) -> LoadedCheckpoint:
    directory = Path(directory)
    meta = read_json(directory / TRAINER_FILE)
    if meta.get("format") != FORMAT:
        raise PolicyError(f"{directory} has checkpoint format {meta.get('format')!r}; expected {FORMAT!r}")
    if world_size is not None and int(meta["world_size"]) != world_size:
        raise PolicyError(
            f"checkpoint {directory} was written by {meta['world_size']} processes; resume it with "
            f"--nproc_per_node={meta['world_size']} (this run has {world_size})"
        )
    return LoadedCheckpoint(directory, meta)

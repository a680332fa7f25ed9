"""The training data pipeline: LeRobot sources -> indexed, filtered, power-sampled draws -> model samples.

:class:`TrainingSet` indexes every source once: it builds each episode's absolute trajectory,
computes the normalisation statistics of the training set (q01/q99 of the chunk-relative action
targets over valid DoFs and frames, of the absolute targets the stationary filter compares, and of
each source's proprioception), drops stationary frames (the drawable frames; chunks still span
every recorded frame), groups episodes by (source, task) and sizes each group's share of the epoch
with power sampling (p = 0.5) and an optional cap.

:class:`WallDataset` streams :class:`policy.sequence.Sample` objects from that plan: per draw, a
multimodal bridge sample with probability ``multimodal_ratio`` (0.1: the report's 9:1 mix), else an
action sample — chunk targets normalised, discrete action codes from the action tokenizer, the
instruction drawn per step (goal or a paraphrase vs the step-level sub-instruction covering the
frame) and proprioception handed to the sequence builder, which drops / perturbs it in training.
Every random choice of a draw comes from a generator seeded by (seed, epoch, draw position), so
samples are reproducible for any number of DataLoader workers and after resuming the sampler.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from policy.config import WallOSSConfig
from policy.data.augment import random_shift
from policy.data.bridge import BridgeGenerator
from policy.data.chunks import Trajectory, absolute_actions, action_chunk
from policy.data.normalize import (
    ACTION_STATS_KINDS,
    NormStats,
    compute_row_stats,
    compute_stats,
    normalize,
    save_stats,
    unnormalize,
)
from policy.data.sampling import EpisodeFrames, TrajectorySampler, power_sampling_counts
from policy.data.seeding import loader_generator, worker_init_fn
from policy.data.source import LeRobotSource
from policy.data.stationary import DEFAULT_THRESHOLD, filter_stationary
from policy.errors import PolicyError
from sim.action_space import ACTION_DIM, ARM_SLICES, ARMS

ACTION_STATS = "action"
ABSOLUTE_STATS = "action.absolute"  # what the stationary filter compares; kept for reference
STATS_FILE = "norm_stats.json"
# Normalised action targets are clamped to [-1.5, 1.5]. With quantiles pooled over every chunk row
# (the default) a clamp shortens the fastest motion, wrist rotation most: at 1.0 the dataset-replay
# oracle replays pot_lid demos at 60% (10 demos, 0.1 s latency), at 1.5 at 95%, at 2.0 and beyond at
# 100%. Trained policies learn more with a clamp than without one (switch_pressing, seed 0, the same
# 50 demos and 6,607 steps: 80.5% at 1.0, 66.0% at a far bound of 10). 1.5 against 1.0, seed 0, the
# same demos and steps, 60 held-out layouts: pot_lid_covering (6,400 steps) 52.2% against 47.0%,
# switch_pressing 71.8% against 79.7%; seed 1, switch_pressing: 72.5% against 83.0%. So 1.5 costs
# switch_pressing ~9 points on two seeds and gains pot_lid ~5 on one; it is kept because at 1.0 the
# pipeline's own chunks cannot replay a pot_lid demo (50 demos: 55% at 1.0, 92% at 1.25, 94% at 1.5).
# 1.25 is not a middle way: it trains switch_pressing no better than 1.5 (60 layouts, seeds 0 / 1:
# 75.3% / 70.5%, against 71.8% / 72.5% at 1.5 and 79.7% / 83.0% at 1.0).
# The replay needs the position targets' tails, not the rotation ones: the arms' 6D rotation alone at
# 1.0 (``PipelineConfig.rotation_clip``), the rest at 1.5, replays pot_lid at 95% (switch at 100%);
# rotation at 1.5 and the rest at 1.0 at 55%, as everything at 1.0 does. But it trains switch_pressing
# as 1.5 does, without 1.0's gain (seed 1, the same demos and steps, 60 layouts: 74.0%).
# Quantiles per chunk row (``PipelineConfig.action_stats``) also replay at 95% (clamped at 1.0), but
# trained policies scored 2-5 points lower with them (policy.train.config, above TrainConfig).
ACTION_CLIP = 1.5


def action_bounds(action_clip: float = ACTION_CLIP, rotation_clip: float | None = None) -> np.ndarray:
    """(26,) clamp of each normalised action target: ``rotation_clip`` on both arms' 6D rotation
    (None: ``action_clip``), ``action_clip`` everywhere else."""
    for name, v in (("action_clip", action_clip), ("rotation_clip", rotation_clip)):
        if v is not None and (isinstance(v, bool) or not v > 0):
            raise PolicyError(f"{name} must be a positive bound on normalised targets, got {v!r}")
    bounds = np.full(ACTION_DIM, action_clip, np.float32)
    if rotation_clip is not None:
        for arm in ARMS:
            bounds[ARM_SLICES[arm][1]] = rotation_clip
    return bounds


def state_stats_key(source: str) -> str:
    return f"observation.state/{source}"


@dataclass(frozen=True)
class PipelineConfig:
    horizon: int | None = None  # frames per chunk; None = one second at each source's fps
    multimodal_ratio: float = 0.1  # share of multimodal draws (action : multimodal = 9 : 1)
    power: float = 0.5  # w_i = n_i ** power
    group_cap: int | None = None  # most draws one (source, task) group may take per epoch
    epoch_trajectories: int | None = None  # N draws per epoch; None = number of trajectories
    goal_probability: float = 0.5  # goal-level (or paraphrase) vs step-level instruction
    stationary_threshold: float | None = DEFAULT_THRESHOLD  # None disables the filter
    stats_max_anchors: int = 4096  # chunk anchors per episode used for the action statistics
    # Smallest q01..q99 range of an action dimension. A DoF that never moves still jitters by float32
    # rounding (~1e-7 after the relative <-> absolute round trip); without a floor that noise would
    # be stretched to the whole [-1, 1] range and read as motion by the stationary filter.
    min_stats_range: float = 1e-3
    action_stats: str = "pooled"  # action quantiles over all chunk rows, or per chunk "rows" (normalize)
    seed: int = 0
    train: bool = True  # proprio dropout/noise, random instruction choice and image augmentation
    image_shift: int = 0  # train-time random translation of each camera image, pixels (policy.data.augment)
    action_clip: float = ACTION_CLIP  # clamp of the normalised action targets (measured: above)
    rotation_clip: float | None = None  # clamp of both arms' 6D rotation targets; None: action_clip

    def __post_init__(self) -> None:
        action_bounds(self.action_clip, self.rotation_clip)  # raises on a bad bound
        if not 0.0 <= self.multimodal_ratio <= 1.0 or not 0.0 <= self.goal_probability <= 1.0:
            raise PolicyError("multimodal_ratio and goal_probability must lie in [0, 1]")
        if self.action_stats not in ACTION_STATS_KINDS:
            raise PolicyError(f"unknown action_stats {self.action_stats!r}; choices: {', '.join(ACTION_STATS_KINDS)}")
        if self.horizon is not None and self.horizon < 1:
            raise PolicyError(f"horizon must be >= 1 or None, got {self.horizon}")


@dataclass(frozen=True)
class EpisodeRef:
    source: int  # index into TrainingSet.sources
    episode: int  # episode position within that source


class TrainingSet:
    """The indexed training set; see the module docstring."""

    def __init__(
        self,
        sources: Sequence[LeRobotSource],
        model_config: WallOSSConfig,
        config: PipelineConfig = PipelineConfig(),
        stats: dict[str, NormStats] | None = None,
    ) -> None:
        if not sources:
            raise PolicyError("a training set needs at least one source")
        names = [s.name for s in sources]
        if len(set(names)) != len(names):
            raise PolicyError(f"source names must be unique, got {names}")
        self.sources = list(sources)
        self.model_config = model_config
        self.config = config
        self.action_bounds = action_bounds(config.action_clip, config.rotation_clip)  # (26,)
        self.episodes = [EpisodeRef(i, e) for i, s in enumerate(self.sources) for e in range(len(s.episodes))]
        self.stats = dict(stats) if stats is not None else self._compute_stats()
        self._check_stats()
        self.kept, self.stationary = self._filter_stationary()
        self.groups = self._groups()
        sizes = {g: len(eps) for g, eps in self.groups.items()}
        total = config.epoch_trajectories if config.epoch_trajectories is not None else len(self.episodes)
        self.counts = power_sampling_counts(sizes, total, config.power, config.group_cap)

    # -- access ----------------------------------------------------------------------------------

    def source_of(self, episode: int) -> tuple[LeRobotSource, int]:
        ref = self.episodes[episode]
        return self.sources[ref.source], ref.episode

    def trajectory(self, episode: int) -> Trajectory:
        src, e = self.source_of(episode)
        return src.trajectory(e)

    def horizon(self, source: LeRobotSource) -> int:
        """One second of frames at the source's rate (or the configured horizon), within the model's."""
        h = self.config.horizon if self.config.horizon is not None else source.fps
        return max(2, min(h, self.model_config.action.horizon))

    def chunk(self, episode: int, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw (H, 26) chunk-relative targets, (H,) validity and (26,) DoF mask of one frame."""
        src, e = self.source_of(episode)
        traj = src.trajectory(e)
        chunk, valid = action_chunk(traj, frame, self.horizon(src))
        return chunk, valid, traj.dof_mask

    def normalized_chunk(self, episode: int, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        chunk, valid, mask = self.chunk(episode, frame)
        normed = normalize(chunk, self.stats[ACTION_STATS], clip=None)
        return np.clip(normed, -self.action_bounds, self.action_bounds).astype(np.float32), valid, mask

    def normalized_state(self, episode: int, frame: int) -> np.ndarray:
        src, e = self.source_of(episode)
        return normalize(src.state(e)[frame], self.stats[state_stats_key(src.name)]).astype(np.float32)

    def denormalize(self, chunk: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Model output (..., H, 26) in normalised units -> chunk-relative targets in robot units."""
        return unnormalize(chunk, self.stats[ACTION_STATS])

    # -- statistics --------------------------------------------------------------------------------

    def _compute_stats(self) -> dict[str, NormStats]:
        rng = np.random.default_rng(self.config.seed)
        chunks, valids, absolute, absolute_valid = [], [], [], []
        for i in range(len(self.episodes)):
            src, e = self.source_of(i)
            traj = src.trajectory(e)
            n = len(traj)
            anchors = (
                np.arange(n)
                if n <= self.config.stats_max_anchors
                else np.sort(rng.choice(n, self.config.stats_max_anchors, replace=False))
            )
            for t in anchors:
                c, v = action_chunk(traj, int(t), self.horizon(src))
                chunks.append(c)
                valids.append(v[:, None] & traj.dof_mask[None])
            absolute.append(absolute_actions(traj))
            absolute_valid.append(np.broadcast_to(traj.dof_mask, (n, traj.dof_mask.size)))
        floor = self.config.min_stats_range
        action = (
            compute_row_stats(chunks, valids)
            if self.config.action_stats == "rows"
            else compute_stats(np.concatenate(chunks), np.concatenate(valids))
        )
        stats = {
            ACTION_STATS: widen(action, floor),
            ABSOLUTE_STATS: widen(compute_stats(np.concatenate(absolute), np.concatenate(absolute_valid)), floor),
        }
        for src in self.sources:
            states = [src.state(e) for e in range(len(src.episodes))]
            stats[state_stats_key(src.name)] = compute_stats(states)
        return stats

    def _check_stats(self) -> None:
        need = [ACTION_STATS, ABSOLUTE_STATS] + [state_stats_key(s.name) for s in self.sources]
        missing = [k for k in need if k not in self.stats]
        if missing:
            raise PolicyError(f"normalisation stats lack {missing}; they hold {sorted(self.stats)}")

    def save_stats(self, directory: str | Path) -> Path:
        """Write the statistics as ``norm_stats.json`` in ``directory`` (beside the checkpoint)."""
        path = Path(directory) / STATS_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        save_stats(self.stats, path)
        return path

    # -- filtering and grouping -------------------------------------------------------------------

    def _filter_stationary(self) -> tuple[list[np.ndarray], dict[str, dict[str, int]]]:
        kept, report = [], {s.name: {"episodes": 0, "frames": 0, "dropped": 0} for s in self.sources}
        for i in range(len(self.episodes)):
            src, _ = self.source_of(i)
            traj = self.trajectory(i)
            if self.config.stationary_threshold is None:
                frames = np.arange(len(traj), dtype=np.int64)
            else:
                frames = filter_stationary(
                    absolute_actions(traj), self.stats[ABSOLUTE_STATS], self.config.stationary_threshold
                ).kept
            kept.append(frames)
            row = report[src.name]
            row["episodes"] += 1
            row["frames"] += len(traj)
            row["dropped"] += len(traj) - len(frames)
        return kept, report

    def _groups(self) -> dict[tuple[str, str], list[EpisodeFrames]]:
        groups: dict[tuple[str, str], list[EpisodeFrames]] = {}
        for i, ref in enumerate(self.episodes):
            src = self.sources[ref.source]
            key = (src.name, src.episodes[ref.episode].group_task)
            groups.setdefault(key, []).append(EpisodeFrames(i, self.kept[i]))
        return groups

    def sampler(self, rank: int = 0, world_size: int = 1) -> TrajectorySampler:
        return TrajectorySampler(self.groups, self.counts, self.config.seed, rank, world_size)

    def summary(self) -> dict:
        """JSON-able report: frames each source lost to the stationary filter, and per-group draws."""
        return {
            "stationary": self.stationary,
            "groups": [
                {"source": s, "task": t, "trajectories": len(self.groups[(s, t)]), "draws": self.counts[(s, t)]}
                for (s, t) in self.groups
            ],
            "config": asdict(self.config),
        }

    def contract(self) -> dict:
        """What inference must reproduce from training, saved with every checkpoint (JSON-able).

        Camera names in the order the model saw them, each camera's image size, the proprioception
        key and width, the action key, control rate and horizon, and where instructions came from.
        """
        src = self.sources[0]
        feats = src.dataset.meta.features
        m = src.mapping
        return {
            "cameras": list(m.cameras),
            "image_size": {view: list(feats[key]["shape"][:2]) for view, key in m.cameras.items()},
            "state_key": m.state_key,
            "state_stats": state_stats_key(src.name),
            "state_dim": int(self.stats[state_stats_key(src.name)].dim),
            "action_key": m.action_key,
            "fps": src.fps,
            "horizon": self.horizon(src),
            "instruction": {
                "source": "annotations" if src.annotations is not None else "task",
                "goal_probability": self.config.goal_probability,
            },
            "sources": [s.name for s in self.sources],
        }

    def report(self) -> str:
        """The summary as printable lines."""
        lines = [
            f"{name}: {r['dropped']} of {r['frames']} frames ({r['episodes']} episodes) dropped as stationary"
            for name, r in self.stationary.items()
        ]
        lines += [
            f"group {g['source']} / {g['task']}: {g['trajectories']} trajectories -> {g['draws']} draws per epoch"
            for g in self.summary()["groups"]
        ]
        return "\n".join(lines)

    # -- instructions -------------------------------------------------------------------------------

    def instruction(self, episode: int, frame: int, rng: np.random.Generator) -> str:
        """Goal-level (the instruction or one of its paraphrases) or the step-level sub-instruction."""
        src, e = self.source_of(episode)
        info = src.episodes[e]
        ann = info.annotation
        goal = [ann.instruction, *ann.paraphrases] if ann is not None else [info.task]
        step = [s.text for s in ann.segments if s.start <= frame < s.end] if ann is not None else []
        if not self.config.train:
            return goal[0]
        if step and rng.random() >= self.config.goal_probability:
            return step[0]
        return goal[int(rng.integers(len(goal)))]


def widen(stats: NormStats, min_range: float) -> NormStats:
    """Stats whose valid dimensions span at least ``min_range`` (narrower ones grow about their middle)."""
    lo, hi = stats.bounds()  # (R, D)
    narrow = np.array(stats.valid)[None] & (hi - lo < min_range)
    mid = (lo + hi) / 2.0
    lo = np.where(narrow, mid - min_range / 2.0, lo)
    hi = np.where(narrow, mid + min_range / 2.0, hi)
    return replace(stats, q01=tuple(float(v) for v in lo.ravel()), q99=tuple(float(v) for v in hi.ravel()))


class WallDataset(torch.utils.data.IterableDataset):
    """Endless stream of model samples from a :class:`TrainingSet` (see the module docstring).

    Draws are sharded over ranks by the sampler and over DataLoader workers by position.
    """

    def __init__(
        self,
        training_set: TrainingSet,
        builder,  # policy.sequence.SequenceBuilder
        tokenizer=None,  # policy.tokenizer.ActionTokenizer; None = no discrete action tokens
        bridge: BridgeGenerator | None = None,
        rank: int = 0,
        world_size: int = 1,
        tokenizer_state: bool = False,  # pass the raw state to encode (state-conditioned RVQ normalises it itself)
    ) -> None:
        super().__init__()
        self.set = training_set
        self.builder = builder
        self.tokenizer = tokenizer
        self.bridge = bridge
        self.sampler = training_set.sampler(rank, world_size)
        self.tokenizer_state = tokenizer_state
        self.fallbacks = 0  # multimodal draws served as action samples (no sim scene for the episode)

    def draw_rng(self, epoch: int, position: int) -> np.random.Generator:
        return np.random.default_rng([self.set.config.seed, self.sampler.rank, epoch, position])

    def kind(self, rng: np.random.Generator) -> str:
        """The first decision of every draw: "multimodal" with probability multimodal_ratio, else "action"."""
        return "multimodal" if rng.random() < self.set.config.multimodal_ratio else "action"

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        workers, worker = (1, 0) if info is None else (info.num_workers, info.id)
        while True:
            if len(self.sampler) == 0:  # this epoch's plan gives this rank nothing: iterating would spin
                raise PolicyError(
                    f"rank {self.sampler.rank} of {self.sampler.world_size} has no draws in an epoch: the dataset "
                    "has too few trajectories for this many ranks (record more episodes or use fewer processes)"
                )
            epoch = self.sampler.epoch
            for draw in self.sampler:
                # The sampler's own position (not a local count): a restored sampler resumes mid-epoch
                # and must give each draw the same rng as the uninterrupted run.
                position = self.sampler.position - 1
                if position % workers == worker:
                    yield self.sample(draw.episode, draw.frame, self.draw_rng(epoch, position))

    def sample(self, episode: int, frame: int, rng: np.random.Generator):
        return self.samples([(episode, frame, rng)])[0]

    def samples(self, draws: Sequence[tuple[int, int, np.random.Generator]]) -> list:
        """The samples of several draws, in order; the same as :meth:`sample` on each.

        The action samples' discrete codes come from one tokenizer call: the RVQ encoder is a small
        transformer whose per-call overhead (~10 ms on a CPU core) dominates a single chunk.
        """
        kinds = [self._kind_of(episode, rng) for episode, _, rng in draws]
        actions = [i for i, kind in enumerate(kinds) if kind == "action"]
        parts = {i: self.set.normalized_chunk(draws[i][0], draws[i][1]) for i in actions}
        codes = self.codes_of([(draws[i][0], draws[i][1], parts[i][0], parts[i][2]) for i in actions])
        coded = dict(zip(actions, codes, strict=True))
        out = []
        for i, (episode, frame, rng) in enumerate(draws):
            if kinds[i] == "multimodal":
                out.append(self.multimodal_sample(episode, frame, rng))
            else:
                out.append(self.action_sample(episode, frame, rng, (*parts[i], coded[i])))
        return out

    def _kind_of(self, episode: int, rng: np.random.Generator) -> str:
        kind = self.kind(rng)
        if kind == "multimodal":
            src, e = self.set.source_of(episode)
            if self.bridge is not None and _has_scene(src, e):
                return kind
            self.fallbacks += 1
        return "action"

    def codes_of(self, chunks: Sequence[tuple[int, int, np.ndarray, np.ndarray]]) -> list:
        """Discrete codes ((num_tokens,), pad -1) of (episode, frame, normalised (H, 26) chunk, (26,)
        DoF mask) items, encoded together per chunk length; ``None`` each without a tokenizer."""
        if self.tokenizer is None or not chunks:
            return [None] * len(chunks)
        out: list = [None] * len(chunks)
        by_len: dict[int, list[int]] = {}
        for i, item in enumerate(chunks):
            by_len.setdefault(item[2].shape[0], []).append(i)
        for idx in by_len.values():
            acts = torch.from_numpy(np.stack([chunks[i][2] for i in idx]))  # (B, H, 26)
            masks = torch.from_numpy(np.stack([chunks[i][3] for i in idx]))  # (B, 26)
            state = None
            if self.tokenizer_state:
                state = torch.from_numpy(np.stack([self._raw_state(*chunks[i][:2]) for i in idx]))  # (B, S)
            codes = self.tokenizer.encode(acts, masks, state).cpu().numpy()
            for row, i in enumerate(idx):
                out[i] = codes[row]
        return out

    def _raw_state(self, episode: int, frame: int) -> np.ndarray:
        src, e = self.set.source_of(episode)
        return src.state(e)[frame].astype(np.float32)

    def action_sample(self, episode: int, frame: int, rng: np.random.Generator, prepared=None):
        """``prepared``: this draw's (chunk, valid, mask, codes) when :meth:`samples` computed them."""
        src, e = self.set.source_of(episode)
        if prepared is None:
            chunk, valid, mask = self.set.normalized_chunk(episode, frame)
            prepared = (chunk, valid, mask, self.codes_of([(episode, frame, chunk, mask)])[0])
        chunk, valid, mask, codes = prepared
        state = self.set.normalized_state(episode, frame)
        images = src.images(e, frame)
        if self.set.config.train and self.set.config.image_shift:
            images = {v: random_shift(img, self.set.config.image_shift, rng) for v, img in images.items()}
        return self.builder.action_sample(
            images=images,
            instruction=self.set.instruction(episode, frame, rng),
            state=state,
            actions=chunk[valid],  # padding is at the end: the builder marks the rest invalid
            dof_mask=mask,
            action_codes=codes,
            train=self.set.config.train,
            rng=rng,
            embodiment=src.mapping.embodiment,
        )

    def multimodal_sample(self, episode: int, frame: int, rng: np.random.Generator):
        src, e = self.set.source_of(episode)
        qa = self.bridge.generate(src, e, frame, rng)
        image = src.images(e, frame)[qa.view]
        return self.builder.multimodal_sample({qa.view: image}, qa.question, qa.answer, src.mapping.embodiment)


def _has_scene(source: LeRobotSource, episode: int) -> bool:
    ann = source.episodes[episode].annotation
    from collection.features import keys_of

    feats = source.dataset.meta.features
    return ann is not None and ann.seed is not None and keys_of(feats).physics_state in feats


def make_loader(
    dataset: WallDataset, batch_size: int, num_workers: int = 0, seed: int = 0, rank: int = 0, epoch: int = 0
) -> torch.utils.data.DataLoader:
    """A DataLoader over ``dataset`` whose workers are seeded per (seed, rank, worker, epoch).

    With a bridge generator the workers are spawned, not forked: a forked child that creates an
    EGL context for MuJoCo rendering hangs, so each spawned worker rebuilds its own scenes.
    """
    spawn = num_workers > 0 and dataset.bridge is not None
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        num_workers=num_workers,
        multiprocessing_context="spawn" if spawn else None,
        collate_fn=dataset.builder.collate,
        worker_init_fn=worker_init_fn(seed, rank, epoch),
        generator=loader_generator(seed, rank),
    )

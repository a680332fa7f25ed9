"""Data math: power sampling, caps, stationary filter, normalisation, sampler resume, worker seeds."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from policy.data import (
    EpisodeFrames,
    NormStats,
    TrajectorySampler,
    compute_row_stats,
    compute_stats,
    filter_stationary,
    largest_remainder,
    load_stats,
    normalize,
    power_sampling_counts,
    power_sampling_shares,
    save_stats,
    unnormalize,
    worker_init_fn,
    worker_seed,
)
from policy.errors import PolicyError

SIZES = {("aloha", "cube"): 100, ("aloha", "cup"): 16, ("mobile", "door"): 9, ("mobile", "rare"): 1}


# -- power sampling --------------------------------------------------------------------------------


def test_power_sampling_hand_computed() -> None:
    # w = sqrt(n) = 10, 4, 3, 1 (sum 18); s = 40 w / 18 = 22.22, 8.89, 6.67, 2.22.
    shares = power_sampling_shares(SIZES, 40)
    assert list(shares.values()) == pytest.approx([400 / 18, 160 / 18, 120 / 18, 40 / 18])
    # Floors 22, 8, 6, 2 sum to 38; the two largest remainders (.89, .67) get the last 2 draws.
    assert list(power_sampling_counts(SIZES, 40).values()) == [22, 9, 7, 2]
    # p = 1 is proportional sampling, p = 0 uniform.
    assert list(power_sampling_counts(SIZES, 126, power=1.0).values()) == [100, 16, 9, 1]
    assert list(power_sampling_counts(SIZES, 40, power=0.0).values()) == [10, 10, 10, 10]


def test_cap_with_iterative_reallocation() -> None:
    # cap 15: A (22.2) is pinned at 15; 25 left over w 4, 3, 1 -> 12.5, 9.375, 3.125; none above 15.
    assert power_sampling_shares(SIZES, 40, cap=15) == pytest.approx(dict(zip(SIZES, [15, 12.5, 9.375, 3.125])))
    assert list(power_sampling_counts(SIZES, 40, cap=15).values()) == [15, 13, 9, 3]
    # cap 11 needs three rounds: A, then B (29·4/8 = 14.5), then C (18·3/4 = 13.5) exceed it.
    assert list(power_sampling_counts(SIZES, 40, cap=11).values()) == [11, 11, 11, 7]
    rng = np.random.default_rng(0)
    for _ in range(50):
        sizes = {i: int(n) for i, n in enumerate(rng.integers(1, 5000, size=rng.integers(2, 30)))}
        total = int(rng.integers(1, 10_000))
        cap = int(np.ceil(total / len(sizes) * rng.uniform(1.0, 3.0)))
        counts = power_sampling_counts(sizes, total, cap=cap)
        assert sum(counts.values()) == total and max(counts.values()) <= cap
    with pytest.raises(PolicyError, match="cannot hold"):
        power_sampling_counts(SIZES, 40, cap=9)


def test_largest_remainder_and_bad_input() -> None:
    assert largest_remainder({"a": 1.5, "b": 1.5, "c": 1.0}, 4) == {"a": 2, "b": 1, "c": 1}  # tie: first key
    with pytest.raises(PolicyError, match="sizes must be >= 0"):
        power_sampling_counts({"a": -1, "b": 3}, 10)
    with pytest.raises(PolicyError, match="every group is empty"):
        power_sampling_counts({"a": 0}, 10)


# -- stationary filter -----------------------------------------------------------------------------


def paused_trajectory() -> tuple[np.ndarray, list[int]]:
    """Moves for 10 frames, pauses 6 (tiny jitter), moves 10, pauses to the end; returns the moving frames."""
    t = np.arange(30)
    moving = (t < 10) | ((t >= 16) & (t < 26))
    speed = np.where(moving, 0.05, 0.0)
    position = np.cumsum(speed)[:, None] * np.array([[1.0, -2.0, 0.5]])  # (30, 3)
    jitter = np.random.default_rng(1).normal(scale=1e-5, size=position.shape)
    actions = np.concatenate([position + jitter, np.zeros((30, 1))], axis=1)  # dim 3: masked, unused
    return actions, [int(i) for i in t[moving]]


def test_stationary_filter_drops_pauses_keeps_motion() -> None:
    actions, moving = paused_trajectory()
    stats = compute_stats(actions, valid=np.array([True, True, True, False]))
    result = filter_stationary(actions, stats, threshold=1e-2)
    # Every moving frame (frame 0 among them) and the last frame, which is always kept although
    # it is paused; the paused frames 10-15 and 26-28 hold the pose of the frame before them.
    assert result.kept.tolist() == [*moving, 29]
    assert result.dropped == 6 + 3
    # A threshold above the per-frame motion subsamples the moving stretches too.
    assert filter_stationary(actions, stats, threshold=0.5).dropped > result.dropped


def test_stationary_filter_compares_with_last_kept_frame() -> None:
    # A slow drift: each step is below the threshold, but the distance from the last KEPT frame
    # crosses it every few steps, so the drift is subsampled rather than dropped entirely.
    drift = np.linspace(0.0, 1.0, 101)[:, None]  # steps of 0.01 in a [0, 1] range: 0.02 normalised
    stats = NormStats((0.0,), (1.0,), (True,), 101)
    kept = filter_stationary(drift, stats, threshold=0.05).kept
    assert kept[0] == 0 and kept[-1] == 100
    assert np.all(np.diff(kept[:-1]) == 3)  # 0.06 >= 0.05 after 3 steps, 0.04 < 0.05 after 2
    assert filter_stationary(np.zeros((1, 1)), stats).kept.tolist() == [0]
    with pytest.raises(PolicyError, match="non-empty"):
        filter_stationary(np.zeros((0, 1)), stats)


# -- normalisation ---------------------------------------------------------------------------------


def test_normalisation_round_trip_mask_and_json(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-3.0, 5.0, size=(1000, 4))
    x[:, 2] = 7.0  # constant dimension
    x[:, 3] = 1e6  # unused DoF padded with garbage: must not matter
    stats = compute_stats(x, valid=np.array([True, True, True, False]))
    assert stats.valid == (True, True, True, False)
    assert stats.q01[0] == pytest.approx(np.quantile(x[:, 0], 0.01))
    assert stats.q99[1] == pytest.approx(np.quantile(x[:, 1], 0.99))
    y = normalize(x, stats, clip=None)
    inside = (x[:, :2] >= stats.q01[:2]) & (x[:, :2] <= stats.q99[:2])
    assert np.all(np.abs(y[:, :2][inside]) <= 1.0)
    assert np.all(y[:, 2:] == 0.0)  # constant and masked dims map to 0
    back = unnormalize(y, stats)
    np.testing.assert_allclose(back[:, :3], x[:, :3], rtol=0, atol=1e-12)
    assert np.all(back[:, 3] == 0.0)
    clipped = normalize(x, stats)
    assert clipped.min() >= -1.0 and clipped.max() <= 1.0 and (~inside).any()
    # torch in, torch out (float32), same numbers.
    t = normalize(torch.as_tensor(x, dtype=torch.float32), stats)
    assert t.dtype == torch.float32 and np.allclose(t.numpy(), clipped, atol=1e-5)
    # JSON beside the checkpoint.
    save_stats({"action": stats}, tmp_path / "norm_stats.json")
    assert load_stats(tmp_path / "norm_stats.json") == {"action": stats}
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(PolicyError, match="not a normalisation stats file"):
        load_stats(tmp_path / "bad.json")
    with pytest.raises(PolicyError, match="last dimension"):
        normalize(np.zeros((2, 3)), stats)


def test_stats_per_value_mask() -> None:
    x = np.array([[0.0, 9.0], [1.0, 9.0], [2.0, -50.0]])
    valid = np.array([[True, True], [True, True], [True, False]])  # frame 2's dim 1 is padding
    stats = compute_stats([x[:2], x[2:]], valid=valid)
    assert stats.q01[1] == stats.q99[1] == 9.0 and stats.count == 3


def test_row_stats_bound_each_chunk_row_by_its_own_quantiles(tmp_path: Path) -> None:
    """Chunk-relative targets grow with the row: per-row quantiles keep a late row's reach unclamped
    and spread an early row over [-1, 1], where pooled quantiles clamp one and squeeze the other."""
    rng = np.random.default_rng(0)
    rows = np.arange(1, 6, dtype=np.float64)  # row k moves about k units
    chunks = [rng.normal(size=(5, 2)) * rows[:, None] for _ in range(400)]  # (H=5, D=2) each
    chunks.append(np.full((3, 2), 50.0))  # a shorter chunk (another rate): only rows 0-2
    valid = [np.ones(c.shape, dtype=bool) for c in chunks]
    valid[0][:, 1] = False
    stats = compute_row_stats(chunks, valid)
    assert (stats.rows, stats.dim, stats.count, stats.valid) == (5, 2, 401, (True, True))
    q01, q99 = stats.bounds()  # (5, 2)
    col = np.array([c[4, 0] for c in chunks[:400]])
    assert q99[4, 0] == pytest.approx(np.quantile(col, 0.99)) and q01[4, 0] == pytest.approx(np.quantile(col, 0.01))
    assert np.all(np.diff(q99[:, 0]) > 0)  # later rows, wider bounds
    chunk = chunks[1]
    y = normalize(chunk, stats, clip=None)
    np.testing.assert_allclose(unnormalize(y, stats), chunk, atol=1e-12)
    pooled = compute_stats(np.concatenate(chunks), np.concatenate(valid))
    assert np.abs(normalize(chunk[:1], stats, clip=None)).max() > np.abs(normalize(chunk[:1], pooled, clip=None)).max()
    # torch, a leading batch, and a model horizon beyond the stats' rows (the last row's bounds)
    long = np.concatenate([chunk, chunk[-1:]])[None]  # (1, 6, 2)
    t = normalize(torch.as_tensor(long), stats, clip=None)
    np.testing.assert_allclose(t[0, 5].numpy(), t[0, 4].numpy())  # row 5 repeats row 4 and its bounds
    with pytest.raises(PolicyError, match="per-row stats"):
        normalize(chunk[0], stats)  # one row without its position
    save_stats({"action": stats}, tmp_path / "norm_stats.json")
    assert load_stats(tmp_path / "norm_stats.json") == {"action": stats}
    with pytest.raises(PolicyError, match="rows x dims"):
        NormStats((0.0,) * 3, (1.0,) * 3, (True, True), 1, rows=2)


# -- sampler ---------------------------------------------------------------------------------------


def make_sampler(seed: int = 7, rank: int = 0, world_size: int = 1) -> TrajectorySampler:
    groups = {
        "big": [EpisodeFrames.full(i, 20 + i) for i in range(6)],
        "small": [EpisodeFrames(100, np.array([3, 5, 8]))],
    }
    counts = power_sampling_counts({g: len(e) for g, e in groups.items()}, 11)
    return TrajectorySampler(groups, counts, seed=seed, rank=rank, world_size=world_size)


def test_sampler_epoch_contents() -> None:
    sampler = make_sampler()
    draws = list(sampler)
    assert len(draws) == 11 and sampler.epoch == 1
    by_group = {g: [d for d in draws if d.group == g] for g in ("big", "small")}
    assert len(by_group["big"]) == 8 and len(by_group["small"]) == 3  # 11·sqrt(6)/(sqrt(6)+1)=7.8
    assert len({d.episode for d in by_group["big"]}) == 6  # every episode before any repeats
    assert all(d.frame in (3, 5, 8) for d in by_group["small"])
    assert all(0 <= d.frame < 20 + d.episode for d in by_group["big"])
    assert list(sampler) != draws  # the next epoch is a new plan
    # Ranks take disjoint shards of the same plan.
    r0, r1 = list(make_sampler(rank=0, world_size=2)), list(make_sampler(rank=1, world_size=2))
    assert sorted(r0 + r1) == sorted(draws) and len(r0) == 6 and len(r1) == 5


def test_sampler_resume_reproduces_draws() -> None:
    reference = make_sampler()
    stream = [d for _ in range(3) for d in reference]  # three epochs
    interrupted = make_sampler()
    first = list(interrupted)  # epoch 0
    it = iter(interrupted)
    first += [next(it) for _ in range(5)]  # 5 draws into epoch 1
    state = interrupted.state_dict()
    assert state["epoch"] == 1 and state["position"] == 5
    resumed = make_sampler()
    resumed.load_state_dict(state)
    rest = list(resumed) + list(resumed)
    assert first + rest == stream
    with pytest.raises(PolicyError, match="does not fit"):
        make_sampler(seed=8).load_state_dict(state)
    assert make_sampler(seed=8).state_dict()["rng_state"] != make_sampler().state_dict()["rng_state"]


# -- worker seeding --------------------------------------------------------------------------------


class RandomDraws(Dataset):
    def __len__(self) -> int:
        return 4

    def __getitem__(self, index: int) -> tuple[int, float, float, float]:
        info = torch.utils.data.get_worker_info()
        return info.id, float(np.random.random()), random.random(), float(torch.rand(()))


def loader_draws(base_seed: int, rank: int = 0) -> dict[int, tuple[float, float, float]]:
    loader = DataLoader(RandomDraws(), batch_size=None, num_workers=2, worker_init_fn=worker_init_fn(base_seed, rank))
    return {worker: (n, r, t) for worker, n, r, t in loader}  # each worker's last draws


def test_worker_seeds_distinct_and_reproducible() -> None:
    seeds = {worker_seed(0, rank, worker, epoch) for rank in range(4) for worker in range(8) for epoch in range(3)}
    assert len(seeds) == 4 * 8 * 3
    np.random.seed(0)
    random.seed(0)  # forked workers inherit this: without reseeding they would draw alike
    a = loader_draws(123)
    assert set(a) == {0, 1}
    for k in range(3):  # numpy, python and torch generators each differ between the workers
        assert a[0][k] != a[1][k]
    assert loader_draws(123) == a  # same seed: same draws
    assert loader_draws(123, rank=1)[0] != a[0]  # another rank: other draws
    assert loader_draws(124)[0] != a[0]

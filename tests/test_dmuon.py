"""DMuon: LPT owner assignment, and 2-rank gloo runs that must match single-process Muon + AdamW."""

from __future__ import annotations

import dataclasses
import faulthandler
import os
import socket
import sys
import time
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch import nn

from policy.errors import PolicyError
from policy.train import (
    OptimConfig,
    WarmupCosine,
    assign_owners_lpt,
    broadcast_module_,
    build_optimizer,
    build_schedule,
    build_schedulers,
    load_state,
    merge_dmuon_shards,
    newton_schulz_cost,
    rank_loads,
    save_state,
)

STEPS = 4
RESUME_AT = 2
GLOBAL_BATCH = 16
CONFIG = OptimConfig(lr=0.02, muon_lr=0.02, weight_decay=0.1, warmup_steps=1, min_lr_ratio=0.2)
MAX_NORM = 0.5  # small enough that clipping is active in these steps


# -- LPT ------------------------------------------------------------------------------------------


def test_newton_schulz_cost_uses_short_side() -> None:
    assert newton_schulz_cost((64, 256)) == 64 * 256 * 64
    assert newton_schulz_cost((256, 64)) == newton_schulz_cost((64, 256))
    with pytest.raises(PolicyError):
        newton_schulz_cost((3, 4, 5))


def test_lpt_assignment_known_costs() -> None:
    # Sorted 7,6,5 fill ranks 0,1,2; 4 -> rank 2 (load 5); 3 -> rank 1 (6); 3 -> rank 0 (7);
    # 2 -> the lighter of ranks 1 and 2 at 9 each, the lower rank on the tie.
    costs = [3, 7, 2, 5, 6, 4, 3]
    owners = assign_owners_lpt(costs, 3)
    assert owners == [1, 0, 1, 2, 1, 2, 0]
    assert rank_loads(costs, owners, 3) == [10, 11, 9]
    # Perfect split exists and LPT finds it.
    assert sorted(rank_loads([5, 5, 4, 4, 3, 3], assign_owners_lpt([5, 5, 4, 4, 3, 3], 2), 2)) == [12, 12]


def test_lpt_balances_a_transformer_stack() -> None:
    d = 512
    shapes = [(3 * d, d), (d, d), (4 * d, d), (d, 4 * d)] * 6 + [(d, 2 * d)] * 3
    costs = [newton_schulz_cost(s) for s in shapes]
    for world in (2, 3, 4, 8):
        loads = rank_loads(costs, assign_owners_lpt(costs, world), world)
        # Graham's bound: LPT makespan <= (4/3 - 1/(3m)) * optimum, and optimum >= max(mean, largest).
        lower = max(sum(costs) / world, max(costs))
        assert max(loads) <= (4 / 3 - 1 / (3 * world)) * lower + 1e-9
    with pytest.raises(PolicyError):
        assign_owners_lpt(costs, 0)


# -- a tiny model run the same way in one process and on two gloo ranks ---------------------------


class MLP(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.inp = nn.Linear(12, 32)
        self.hidden = nn.Linear(32, 24)
        self.out = nn.Linear(24, 6)
        self.unused = nn.Linear(6, 6)  # never called: no grad anywhere, must be skipped, not hang

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.tanh(self.hidden(torch.tanh(self.inp(x)))))


def make_model() -> MLP:
    torch.manual_seed(0)
    return MLP()


def split(model: nn.Module) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    muon = [p for p in model.parameters() if p.ndim == 2]
    adamw = [p for p in model.parameters() if p.ndim != 2]
    return muon, adamw


def batch(step: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(100 + step)
    return torch.randn(GLOBAL_BATCH, 12, generator=g), torch.randn(GLOBAL_BATCH, 6, generator=g)


def train(model: MLP, runtime: str, steps: range, rank: int, world: int, state: dict | None = None, micro: int = 1):
    muon, adamw = split(model)
    # Two Muon groups (the second at half the LR) so group bookkeeping across owners is exercised;
    # norms and biases on AdamW without weight decay.
    muon_groups = [{"params": muon[:2]}, {"params": muon[2:], "lr": CONFIG.muon_lr / 2}]
    adamw_groups = [{"params": adamw, "weight_decay": 0.0}]
    opt = build_optimizer(muon_groups, adamw_groups, dataclasses.replace(CONFIG, runtime=runtime))
    scheds = build_schedule(opt, CONFIG, total_steps=STEPS)
    if state is not None:
        opt.load_state_dict(state["optim"])
        for s, sd in zip(scheds, state["scheds"], strict=True):
            s.load_state_dict(sd)
    opt.install_wait_hooks(model)
    norms = []
    per = GLOBAL_BATCH // (world * micro)
    for step in steps:
        x, y = batch(step)
        for m in range(micro):  # gradient accumulation: the mean of the micro-batch gradients
            rows = slice((rank * micro + m) * per, (rank * micro + m + 1) * per)
            (nn.functional.mse_loss(model(x[rows]), y[rows]) / micro).backward()
        opt.sync_gradients()
        norms.append(float(opt.clip_grad_norm_(MAX_NORM)))
        opt.step()
        for s in scheds:
            s.step()
        opt.zero_grad()
    opt.finish()
    return opt, scheds, norms


def params_of(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _worker(rank: int, world: int, out: str) -> None:
    faulthandler.enable(all_threads=True)  # a native abort prints where each thread was
    torch.set_num_threads(1)
    # A file store in the run's own folder: no TCP store served by rank 0 for the other rank to outlive
    # at teardown, and no free port to race other tests for.
    store = f"file://{Path(out) / 'rendezvous'}"
    dist.init_process_group("gloo", init_method=store, rank=rank, world_size=world)
    try:
        out_dir = Path(out)
        for runtime in ("dmuon", "replicated"):
            model = make_model()
            if rank == 1:  # a different start on rank 1, replaced by rank 0's weights
                nn.init.normal_(model.hidden.weight)
            broadcast_module_(model)
            opt, _, norms = train(model, runtime, range(STEPS), rank, world)
            save_state({"params": params_of(model), "norms": norms}, out_dir / f"{runtime}_full_r{rank}")
            if runtime == "dmuon":
                ids = [id(p) for p in opt.muon.params]
                # One more step: the next forward's pre-hooks wait for the matrices it reads, so only
                # the never-called layer's broadcast is still outstanding afterwards.
                model(torch.randn(2, 12)).sum().backward()
                opt.sync_gradients()
                opt.step()
                launched = opt.muon.pending
                model(torch.randn(2, 12))
                after_forward = opt.muon.pending
                opt.finish()
                save_state(
                    {
                        "owners": opt.muon.owners,
                        "pending": [launched, after_forward, opt.muon.pending],
                        "with_momentum": sorted(ids.index(id(p)) for p in opt.muon.optimizer.state),
                    },
                    out_dir / f"owners_r{rank}",
                )
            # Interrupted run: train to RESUME_AT, checkpoint through safetensors/JSON, rebuild, continue.
            model = make_model()
            opt, scheds, _ = train(model, runtime, range(RESUME_AT), rank, world)
            stem = out_dir / f"{runtime}_ckpt_r{rank}"
            ckpt = {"optim": opt.state_dict(), "scheds": [s.state_dict() for s in scheds], "params": params_of(model)}
            save_state(ckpt, stem)
            dist.barrier()
            saved = load_state(stem)
            if runtime == "dmuon":  # resume from all shards merged, as after a world-size change
                shards = [load_state(out_dir / f"{runtime}_ckpt_r{r}")["optim"]["muon"] for r in range(world)]
                saved["optim"]["muon"] = merge_dmuon_shards(shards)
            model = make_model()
            model.load_state_dict(saved["params"])
            train(model, runtime, range(RESUME_AT, STEPS), rank, world, state=saved)
            save_state({"params": params_of(model)}, out_dir / f"{runtime}_resumed_r{rank}")
        # Neither rank tears its group down while the other may still be talking to it. Two suite runs
        # (with a TCP store) lost a rank to SIGABRT, "terminate called without an active exception",
        # after every result file above was written: at teardown. 47 runs outside the suite did not.
        dist.barrier()
    finally:
        dist.destroy_process_group()
    # One more suite run (file store, barrier above) lost rank 1 the same way, and faulthandler showed
    # the abort with no Python frame on any thread: in interpreter finalisation, after every result
    # was written and the group destroyed (a C++ thread object destroyed while still joinable). The
    # work is done and saved, so skip finalisation; an exception above still propagates normally.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def two_rank_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dmuon")
    ctx = mp.start_processes(_worker, args=(2, str(out)), nprocs=2, join=False, start_method="spawn")
    deadline = time.monotonic() + 300
    while not ctx.join(timeout=1):
        if time.monotonic() > deadline:
            for p in ctx.processes:
                p.kill()
            pytest.fail("2-rank gloo run did not finish in 300 s")
    return out


@pytest.fixture(scope="module")
def reference() -> tuple[dict[str, torch.Tensor], list[float]]:
    """Single-process Muon + AdamW on the same global batches, accumulated over the two halves.

    Accumulating (g0/2 + g1/2) is bitwise the distributed mean (g0 + g1)/2, so the comparison can be
    tight. A full-batch backward differs from it by float rounding only, but Muon's bf16
    Newton–Schulz amplifies rounding along small singular directions (~3.4x per iteration), so the
    parameters of a full-batch run drift apart by ~1e-3 after a few steps while the maths is the same;
    the full-batch run is still compared through the gradient norms, which are not amplified.
    """
    model = make_model()
    _, _, norms = train(model, "local", range(STEPS), rank=0, world=1, micro=2)
    _, _, full_norms = train(make_model(), "local", range(1), rank=0, world=1)
    assert full_norms[0] == pytest.approx(norms[0], rel=1e-6)
    return params_of(model), norms


def assert_params_close(got: dict[str, torch.Tensor], want: dict[str, torch.Tensor]) -> None:
    assert got.keys() == want.keys()
    for k in want:
        assert torch.allclose(got[k], want[k], rtol=0, atol=1e-6), f"{k}: max diff {(got[k] - want[k]).abs().max():.2e}"


@pytest.mark.parametrize("runtime", ["dmuon", "replicated"])
def test_two_ranks_match_single_process(two_rank_results: Path, reference, runtime: str) -> None:
    want, want_norms = reference
    initial = params_of(make_model())
    assert not torch.allclose(want["hidden.weight"], initial["hidden.weight"])  # training moved it
    assert torch.equal(want["unused.weight"], initial["unused.weight"])  # no grad: not stepped, not decayed
    assert max(want_norms) > MAX_NORM  # clipping was exercised
    for rank in range(2):
        got = load_state(two_rank_results / f"{runtime}_full_r{rank}")
        assert_params_close(got["params"], want)
        assert got["norms"] == pytest.approx(want_norms, rel=1e-5)


@pytest.mark.parametrize("runtime", ["dmuon", "replicated"])
def test_resume_from_checkpoint_matches_uninterrupted(two_rank_results: Path, runtime: str) -> None:
    for rank in range(2):
        full = load_state(two_rank_results / f"{runtime}_full_r{rank}")["params"]
        resumed = load_state(two_rank_results / f"{runtime}_resumed_r{rank}")["params"]
        for k in full:
            assert torch.allclose(resumed[k], full[k], rtol=0, atol=1e-6), k


def test_dmuon_shards_resume_on_another_world_size(two_rank_results: Path, reference) -> None:
    """The 2-rank DMuon checkpoint, merged, resumes a 1-rank DMuon run that ends where the 2-rank one does."""
    shards = [load_state(two_rank_results / f"dmuon_ckpt_r{r}") for r in range(2)]
    with pytest.raises(PolicyError, match="one shard per rank"):
        merge_dmuon_shards([shards[0]["optim"]["muon"]])
    saved = load_state(two_rank_results / "dmuon_ckpt_r0")
    saved["optim"]["muon"] = merge_dmuon_shards([s["optim"]["muon"] for s in shards])
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{_free_port()}", rank=0, world_size=1)
    try:
        with pytest.raises(PolicyError, match="merge_dmuon_shards"):  # one rank's shard alone
            train(make_model(), "dmuon", range(RESUME_AT, STEPS), rank=0, world=1, state=shards[0], micro=2)
        model = make_model()
        model.load_state_dict(saved["params"])
        train(model, "dmuon", range(RESUME_AT, STEPS), rank=0, world=1, state=saved, micro=2)
    finally:
        dist.destroy_process_group()
    assert_params_close(params_of(model), reference[0])


def test_momentum_on_owner_and_forward_hooks_wait(two_rank_results: Path) -> None:
    r0, r1 = (load_state(two_rank_results / f"owners_r{r}") for r in range(2))
    owners = r0["owners"]
    assert r0["pending"] == r1["pending"] == [4, 1, 0]
    assert owners == r1["owners"] and set(owners) == {0, 1}
    for rank, got in enumerate((r0, r1)):
        used = [i for i, o in enumerate(owners) if o == rank and i != 3]  # matrix 3 (unused) never gets state
        assert got["with_momentum"] == used


def test_local_clipping_matches_torch() -> None:
    model, twin = make_model(), make_model()
    x, y = batch(0)
    for m in (model, twin):
        (100 * nn.functional.mse_loss(m(x), y)).backward()
    opt = build_optimizer(*split(model))
    norm = opt.clip_grad_norm_(1.0)
    want = torch.nn.utils.clip_grad_norm_(twin.parameters(), 1.0)
    assert float(norm) == pytest.approx(float(want)) and float(norm) > 1.0
    for p, q in zip(model.parameters(), twin.parameters(), strict=True):
        assert (p.grad is None and q.grad is None) or torch.allclose(p.grad, q.grad)


def test_build_optimizer_rejects_bad_splits() -> None:
    model = make_model()
    muon, adamw = split(model)
    with pytest.raises(PolicyError, match="2-D"):
        build_optimizer(muon + adamw[:1], adamw[1:])
    with pytest.raises(PolicyError, match="is in the Muon list and in the AdamW list"):
        build_optimizer(muon, adamw + muon[:1])
    with pytest.raises(PolicyError, match="runtimes: local, replicated, dmuon"):
        build_optimizer(muon, adamw, OptimConfig(runtime="zero"))
    with pytest.raises(PolicyError, match="torch.distributed"):
        build_optimizer(muon, adamw, OptimConfig(runtime="dmuon"))


# -- schedule and checkpoint I/O ------------------------------------------------------------------


def test_warmup_cosine_values_and_scheduler_state() -> None:
    sched = WarmupCosine(warmup_steps=4, total_steps=14, min_ratio=0.1)
    assert [sched(s) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert sched(4) == 1.0  # cosine starts at its peak
    assert sched(9) == pytest.approx(0.1 + 0.9 * 0.5)  # half way through the decay
    assert sched(14) == pytest.approx(0.1) and sched(100) == pytest.approx(0.1)
    with pytest.raises(PolicyError):
        WarmupCosine(warmup_steps=5, total_steps=3)

    model = make_model()
    opt = build_optimizer(*split(model), OptimConfig(lr=1e-3, muon_lr=1e-3, warmup_steps=4))
    scheds = build_schedule(opt, OptimConfig(lr=1e-3, warmup_steps=4, min_lr_ratio=0.1), total_steps=14)
    for _ in range(6):
        opt.step()
        for s in scheds:
            s.step()
    lrs = [o.param_groups[0]["lr"] for o in opt.optimizers]
    assert lrs == pytest.approx([1e-3 * sched(6)] * 2)
    # A fresh scheduler restored from the saved state continues at the same step and schedule.
    saved = [s.state_dict() for s in scheds]
    assert saved[0]["lr_lambdas"][0] == {"warmup_steps": 4, "total_steps": 14, "min_ratio": 0.1}
    opt2 = build_optimizer(*split(make_model()), OptimConfig(lr=1e-3, muon_lr=1e-3))
    scheds2 = build_schedulers(opt2.optimizers, WarmupCosine(1, 2))
    for s, sd in zip(scheds2, saved, strict=True):
        s.load_state_dict(sd)
        s.step()
    assert opt2.optimizers[1].param_groups[0]["lr"] == pytest.approx(1e-3 * sched(7))


def test_state_io_round_trip(tmp_path: Path) -> None:
    model = make_model()
    opt = build_optimizer(*split(model))
    nn.functional.mse_loss(model(torch.randn(4, 12)), torch.randn(4, 6)).backward()
    opt.step()
    state = opt.state_dict()
    save_state(state, tmp_path / "optim")
    back = load_state(tmp_path / "optim")
    assert back["adamw"]["param_groups"][0]["betas"] == (0.9, 0.95)  # tuples survive JSON
    assert set(back["muon"]["optimizer"]["state"]) == set(state["muon"]["optimizer"]["state"])  # int keys
    for i, st in state["adamw"]["state"].items():
        for k, v in st.items():
            assert torch.equal(back["adamw"]["state"][i][k], v)
    opt.load_state_dict(back)
    with pytest.raises(PolicyError, match="does not exist"):
        load_state(tmp_path / "missing")
    with pytest.raises(PolicyError, match="format"):
        opt.muon.load_state_dict({"format": "dmuon-v1"})

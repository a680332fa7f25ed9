"""The trainer: overfitting, checkpoints, exact resume after kill -9, torchrun, gradient shares, inference."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import subprocess_env, tiny_dataset

from policy.errors import PolicyError
from policy.train import resume_state as ckpt
from policy.train.cli import add_train_arguments, config_from_args
from policy.train.config import TrainConfig
from policy.train.grad_share import gradient_shares, term_weights, vl_expert_params
from policy.train.metrics import MetricsWriter, read_metrics, truncate_after
from policy.train.trainer import train

REPO = Path(__file__).resolve().parent.parent
# Issue #5's bar. Measured on the 2-core CI machine (lr 1e-2, batch 4, cosine over the run):
# runs vary a lot: 200 steps gave 5.8x-13x, 300 steps 23x; batch 2 (250 steps) 5.7x, lr 3e-3 9x at 300.
OVERFIT_STEPS = 300
# The released architecture feeds the flow time only at the Action expert's input (no adaRMS): on
# one 6-frame episode it memorises 3.2x in 300 steps at lr 1e-3 (the adaRMS variant before it: 22x
# at 1e-2, where the released one reaches only 1.7x). benchmarks/learn_loop.py shows it learning tasks.
OVERFIT_FACTOR = 2.5
OVERFIT_LR = 1e-3  # a short run: the fine-tuning default (5e-5) is for pretrained weights, not from scratch
FAST = dict(preset="debug", tokenizer_steps=20, mm_ratio=0.0, grad_share_every=0, batch_size=2)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return tiny_dataset(tmp_path_factory.mktemp("train_data"))


@pytest.fixture(scope="module")
def six_frames(tmp_path_factory) -> Path:
    return tiny_dataset(tmp_path_factory.mktemp("overfit_data"), frames=6)


@pytest.fixture
def one_thread():
    """In-process runs use one thread, like the subprocesses they are compared with (bit-equal sums)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "policy.train", *args, "--no-progress"]


def _args(dataset: Path, out: Path, steps: int, save_every: int, **extra) -> list[str]:
    opts = {**FAST, **extra}
    argv = ["--dataset", str(dataset), "--out", str(out), "--steps", str(steps), "--save-every", str(save_every)]
    for key, value in opts.items():
        argv += [f"--{key.replace('_', '-')}", str(value)]
    return argv


# -- pure pieces ----------------------------------------------------------------------------------


def test_config_validation_names_choices(tmp_path):
    with pytest.raises(PolicyError, match="presets: "):
        TrainConfig(datasets=("x",), out=str(tmp_path), preset="nope")
    with pytest.raises(PolicyError, match="choices: action, velocity"):
        TrainConfig(datasets=("x",), out=str(tmp_path), loss="x-space")
    with pytest.raises(PolicyError, match="pick one"):
        TrainConfig(datasets=("x",), out=str(tmp_path), flow_only=True, stop_gradient=True)
    saved = TrainConfig(datasets=("x",), out=str(tmp_path), lr=1e-4)
    with pytest.raises(PolicyError, match="lr: saved 0.0001, given 0.001"):
        saved.resumed_with({"lr": 1e-3})
    assert saved.resumed_with({"save_every": 7, "lr": 1e-4}).save_every == 7
    assert saved.resumed_with({"out": "/moved/run"}).out == "/moved/run"  # a moved run resumes where it lies
    with pytest.raises(PolicyError, match="choices: auto, on, off"):
        TrainConfig(datasets=("x",), out=str(tmp_path), fsdp="maybe")
    with pytest.raises(PolicyError, match="choices: pooled, rows"):
        TrainConfig(datasets=("x",), out=str(tmp_path), action_stats="median")
    with pytest.raises(PolicyError, match="rotation_clip must be a positive bound on normalised targets, got 0"):
        TrainConfig(datasets=("x",), out=str(tmp_path), rotation_clip=0)
    # action quantiles pooled over the chunk rows in both recipes (measured: RECIPES), per row on request
    assert TrainConfig(datasets=("x",), out=str(tmp_path)).action_stats == "pooled"
    assert TrainConfig(datasets=("x",), out=str(tmp_path), init="ckpt").action_stats == "pooled"
    assert TrainConfig(datasets=("x",), out=str(tmp_path), action_stats="rows").action_stats == "rows"


def test_cli_maps_ablation_switches(tmp_path):
    import argparse

    parser = add_train_arguments(argparse.ArgumentParser())
    args = parser.parse_args(
        [
            "--dataset",
            "a",
            "--dataset",
            "b",
            "--out",
            str(tmp_path),
            "--flow-only",
            "--tokenizer",
            "fast",
            "--loss",
            "velocity",
            "--lr",
            "3e-4",
            "--action-stats",
            "pooled",
            "--rotation-clip",
            "1.0",
        ]
    )
    config, given = config_from_args(args)
    assert config.datasets == ("a", "b") and config.flow_only and not config.stop_gradient
    assert (config.action_stats, config.action_clip, config.rotation_clip) == ("pooled", 1.5, 1.0)
    assert (config.tokenizer, config.loss, config.lr, config.strategy) == ("fast", "velocity", 3e-4, "flow-only")
    assert "steps" not in given  # defaults are not "given", so --resume can tell them apart
    model_cfg = config.model_config(__import__("policy").WallOSSConfig.preset("debug"))
    assert model_cfg.loss.flow_only and model_cfg.flow.loss == "velocity"


def test_metrics_truncate_drops_redone_steps_and_torn_lines(tmp_path):
    path = tmp_path / "metrics.jsonl"
    with MetricsWriter(path) as w:
        for step in range(1, 6):
            w.write({"step": step, "loss": float(step), "nan": float("nan")})
    with path.open("a") as f:
        f.write('{"step": 6, "lo')  # killed mid-write
    assert [r["step"] for r in read_metrics(path)] == [1, 2, 3, 4, 5]
    assert read_metrics(path)[0]["nan"] is None
    assert truncate_after(path, 3) == 2
    assert [r["step"] for r in read_metrics(path)] == [1, 2, 3]


def test_interrupted_save_leaves_previous_checkpoint(tmp_path):
    """A kill during a save (tmp folder half written, never renamed) changes nothing visible."""
    first = ckpt.SavePlan(tmp_path, 2)
    first.prepare()
    (first.tmp / ckpt.TRAINER_FILE).write_text(json.dumps({"format": ckpt.FORMAT, "step": 2, "world_size": 1}))
    first.commit()
    broken = ckpt.SavePlan(tmp_path, 4)
    broken.prepare()
    (broken.tmp / "optimizer_rank0.safetensors").write_bytes(b"partial")
    assert ckpt.latest_checkpoint(tmp_path) == first.final.resolve()
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["step_000002"]
    broken.prepare()  # the next attempt clears the stale folder
    assert not any(broken.tmp.iterdir())
    (tmp_path / ckpt.LATEST).write_text("../../etc\n")  # a pointer outside the run is ignored
    assert ckpt.latest_checkpoint(tmp_path) == first.final


def test_rng_state_round_trips_through_safetensors_and_json(tmp_path):
    from policy.train.state_io import load_state, save_state

    torch.manual_seed(3)
    np.random.seed(3)
    save_state(ckpt.rng_state(), tmp_path / "rng")
    expected = (torch.rand(3), np.random.rand(3), __import__("random").random())
    torch.manual_seed(99)
    np.random.seed(99)
    ckpt.set_rng_state(load_state(tmp_path / "rng"))
    got = (torch.rand(3), np.random.rand(3), __import__("random").random())
    assert torch.equal(expected[0], got[0]) and np.array_equal(expected[1], got[1]) and expected[2] == got[2]


def test_gradient_shares_follow_the_ablations():
    """Shares sum to 1; stop-gradient gives flow share 0 on the VL expert, flow-only gives act-CE 0."""
    from model_fixtures import make_batch

    from policy import WallOSSConfig
    from policy.model import WallOSS
    from policy.sequence import SequenceBuilder

    torch.manual_seed(0)
    config = WallOSSConfig.preset("debug")
    model = WallOSS(config)
    batch = make_batch(SequenceBuilder(config))  # an action sample and a grounding (multimodal) sample
    losses = model.compute_loss(batch)
    shares = gradient_shares(losses, term_weights(config.loss), vl_expert_params(model))
    total = sum(shares[f"grad_share_{t}"] for t in ("flow", "act_ce", "mm_ce"))
    assert total == pytest.approx(1.0)
    assert min(shares["grad_share_flow"], shares["grad_share_act_ce"], shares["grad_share_mm_ce"]) > 0
    losses["loss"].backward()  # the graph survived the per-term passes

    for field, zero in (("stop_gradient", "grad_share_flow"), ("flow_only", "grad_share_act_ce")):
        cfg = config.replace(loss=config.loss.__class__(**{**config.loss.__dict__, field: True}))
        model.config = cfg
        shares = gradient_shares(model.compute_loss(batch), term_weights(cfg.loss), vl_expert_params(model))
        assert shares[zero] == 0.0 and sum(
            shares[f"grad_share_{t}"] for t in ("flow", "act_ce", "mm_ce")
        ) == pytest.approx(1.0)


# -- training runs --------------------------------------------------------------------------------


def _memorisation_loss(trainer, repeats: int = 8) -> float:
    """Flow loss over every drawable frame, without train-time proprio dropout/noise, at fixed noise and tau."""
    import dataclasses

    from policy.data.pipeline import WallDataset

    tset = trainer.training_set
    eval_set = type(tset)(tset.sources, tset.model_config, dataclasses.replace(tset.config, train=False), tset.stats)
    ds = WallDataset(eval_set, trainer.builder, trainer.tokenizer)
    rng = np.random.default_rng(0)
    samples = [ds.action_sample(e, int(f), rng) for e, frames in enumerate(eval_set.kept) for f in frames]
    batch = trainer.builder.collate(samples)
    model, cfg = trainer.model, trainer.model.config
    losses = []
    # Beta sampling takes no generator: a forked, reseeded global RNG gives the same noise and tau on
    # every call (before and after training) without disturbing the training run's own draws.
    with torch.no_grad(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        for _ in range(repeats):
            noise = torch.randn(batch.actions.shape)
            u = torch.distributions.Beta(cfg.flow.beta_alpha, cfg.flow.beta_beta).sample((batch.batch_size,))
            tau = cfg.flow.time_scale * (1 - u)
            losses.append(float(model.compute_loss(batch, noise=noise, tau=tau)["flow"]))
    return float(np.mean(losses))


@pytest.mark.timeout(300)
def test_overfit_debug_preset_drops_flow_loss(six_frames, tmp_path, one_thread):
    """One 6-frame episode, the report's recipe (Muon + AdamW, cosine, clip 1.0): the flow loss on the
    training frames (eval mode: no proprio dropout, fixed noise and tau) falls at least OVERFIT_FACTOR-fold."""
    from policy.train.trainer import Trainer

    out = tmp_path / "overfit"
    config = TrainConfig(
        datasets=(str(six_frames),),
        out=str(out),
        steps=OVERFIT_STEPS,
        save_every=1000,
        lr=OVERFIT_LR,
        warmup_steps=5,
        image_shift=0,
        **{**FAST, "batch_size": 4},
    )
    trainer = Trainer(config, progress=False)
    try:
        before = _memorisation_loss(trainer)
        trainer.run()
        trainer.model.eval()
        after = _memorisation_loss(trainer)
    finally:
        trainer.close()
    flow = [r["flow"] for r in read_metrics(out / "metrics.jsonl")]
    assert len(flow) == OVERFIT_STEPS and np.mean(flow[-10:]) < np.mean(flow[:5])
    print(f"overfit: flow loss {before:.4f} -> {after:.4f} ({before / after:.1f}x) in {OVERFIT_STEPS} steps")
    assert after * OVERFIT_FACTOR <= before, f"flow loss on the training frames {before:.4f} -> {after:.4f}"


@pytest.mark.timeout(300)
def test_resume_after_kill9_reproduces_losses_then_infers(dataset, tmp_path, one_thread):
    steps = 6
    ref = tmp_path / "ref"
    train(
        TrainConfig(
            datasets=(str(dataset),), out=str(ref), steps=steps, save_every=2, **{**FAST, "grad_share_every": 3}
        ),
        progress=False,
    )
    expected = read_metrics(ref / "metrics.jsonl")

    run = tmp_path / "killed"
    proc = subprocess.Popen(
        _cli(*_args(dataset, run, steps, 2, grad_share_every=3)),
        cwd=REPO,
        env=subprocess_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 200
        while not (run / ckpt.CHECKPOINTS / "step_000002").is_dir():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    resumed_from = ckpt.latest_checkpoint(run)
    assert resumed_from is not None and int(resumed_from.name.split("_")[1]) < steps

    summary = train(
        TrainConfig.from_dict({**ckpt.open_checkpoint(resumed_from).meta["train_config"]}),
        resume=True,
        given={"out": str(run)},
        progress=False,
    )
    got = read_metrics(run / "metrics.jsonl")
    assert [r["step"] for r in got] == list(range(1, steps + 1))
    for key in ("loss", "flow", "act_ce", "grad_norm", "lr"):
        np.testing.assert_allclose([r[key] for r in got], [r[key] for r in expected], rtol=1e-5, atol=1e-7, err_msg=key)
    assert got[2]["grad_share_flow"] == pytest.approx(expected[2]["grad_share_flow"], rel=1e-4)
    assert json.loads((run / "status.json").read_text())["state"] == "done"

    # Inference from the final checkpoint: weights + tokenizer + stats are all in it.
    from policy.data.normalize import load_stats, unnormalize
    from policy.data.pipeline import ACTION_STATS, PipelineConfig, TrainingSet, WallDataset
    from policy.model import WallOSS
    from policy.sequence import SequenceBuilder
    from policy.tokenizer import load_action_tokenizer
    from policy.train.data import open_sources

    final = ckpt.open_checkpoint(Path(summary["checkpoint"]))
    assert final.step == steps
    model = WallOSS.from_pretrained(final.model_dir).eval()
    stats = load_stats(final.stats_path)
    tokenizer = load_action_tokenizer(final.tokenizer_dir)
    assert model.config.action_vocab_size == tokenizer.vocab_size
    tset = TrainingSet(open_sources([dataset]), model.config, PipelineConfig(multimodal_ratio=0.0, train=False), stats)
    ds = WallDataset(tset, SequenceBuilder(model.config))
    batch = ds.builder.collate([ds.action_sample(0, 3, np.random.default_rng(0))])
    actions = model.sample_actions(batch, num_steps=4)
    assert actions.shape == (1, model.config.action.horizon, 26) and torch.isfinite(actions).all()
    robot_units = unnormalize(actions[0], stats[ACTION_STATS])
    assert torch.isfinite(torch.as_tensor(robot_units)).all()

    # The checkpoint records what inference must reproduce, and the policy holds observations to it.
    from policy.inference import load_policy

    contract = final.meta["data_contract"]
    assert contract["cameras"] == ["head", "left_wrist", "right_wrist"] and contract["state_key"] == "observation.state"
    assert contract["image_size"]["head"] == [32, 32] and contract["fps"] == 10 and contract["horizon"] == 10
    assert contract["execute_rows"] == 20  # the from-scratch recipe's rows per chunk (rollouts cap it at horizon)
    policy = load_policy(summary["checkpoint"])
    assert policy.cameras == ("head", "left_wrist", "right_wrist") and policy.metadata["contract"] == contract
    state = np.zeros(contract["state_dim"], dtype=np.float32)
    imgs = {c: np.zeros((32, 32, 3), np.uint8) for c in reversed(contract["cameras"])}  # any dict order works
    assert policy.infer({"images": imgs, "state": state, "instruction": "sort"})["actions"].shape[1] == 26
    with pytest.raises(PolicyError, match="camera 'head' sends 64x64 images; the policy was trained on 32x32"):
        policy.infer({"images": {**imgs, "head": np.zeros((64, 64, 3), np.uint8)}, "state": state, "instruction": "x"})
    with pytest.raises(PolicyError, match=r"lacks cameras \['left_wrist'\]"):
        policy.infer(
            {"images": {c: i for c, i in imgs.items() if c != "left_wrist"}, "state": state, "instruction": "x"}
        )


def test_fresh_run_refuses_existing_run_dir(dataset, tmp_path):
    run = tmp_path / "run"
    plan = ckpt.SavePlan(run, 1)
    plan.prepare()
    (plan.tmp / ckpt.TRAINER_FILE).write_text(json.dumps({"format": ckpt.FORMAT, "step": 1, "world_size": 1}))
    plan.commit()
    with pytest.raises(PolicyError, match="pass --resume"):
        train(TrainConfig(datasets=(str(dataset),), out=str(run), steps=2, **FAST), progress=False)


@pytest.mark.timeout(300)
def test_torchrun_two_processes_cpu(dataset, tmp_path):
    run = tmp_path / "ddp"
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [
        str(torchrun),
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "policy.train",
        *_args(dataset, run, 2, 2, batch_size=1),
        "--no-progress",
    ]
    result = subprocess.run(cmd, cwd=REPO, env=subprocess_env(), capture_output=True, text=True, timeout=280)
    assert result.returncode == 0, result.stderr[-3000:]
    final = ckpt.latest_checkpoint(run)
    assert final is not None and final.name == "step_000002"
    meta = ckpt.open_checkpoint(final, world_size=2).meta
    assert meta["world_size"] == 2
    shards = [ckpt.open_checkpoint(final).optimizer_state(r)["muon"] for r in (0, 1)]
    assert all(s["format"] == "dmuon-v1" for s in shards)
    owned = [set(s["state"]) for s in shards]
    assert owned[0] and owned[1] and not owned[0] & owned[1]  # each matrix's momentum lives on one owner
    assert len(read_metrics(run / "metrics.jsonl")) == 2


def test_weight_ema_averages_trained_parameters_and_swaps_back():
    from policy.train.ema import WeightEMA

    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Linear(2, 1))
    model[1].bias.requires_grad_(False)  # frozen: never averaged
    ema = WeightEMA(model, decay=0.5)
    assert "1.bias" not in ema.names and len(ema.names) == 3
    start = model[0].weight.detach().clone()
    with torch.no_grad():
        model[0].weight.add_(1.0)
    ema.update()  # rate min(0.5, 1/10) = 0.1: the average moves 90% of the way
    np.testing.assert_allclose(ema.shadow[0], start + 0.9, rtol=1e-6)
    with torch.no_grad():
        model[0].weight.add_(1.0)
    ema.update()  # rate min(0.5, 2/11)
    expected = (start + 0.9) * (2 / 11) + (start + 2.0) * (9 / 11)
    np.testing.assert_allclose(ema.shadow[0], expected, rtol=1e-6)
    trained = model[0].weight.detach().clone()
    with ema.swapped_into(model) as averaged:
        np.testing.assert_allclose(averaged[0].weight.detach(), expected, rtol=1e-6)
    torch.testing.assert_close(model[0].weight.detach(), trained)  # the trained weights are back
    with pytest.raises(PolicyError, match=r"ema_decay must lie in \(0, 1\)"):
        WeightEMA(model, decay=1.0)


@pytest.mark.timeout(300)
def test_ema_checkpoints_serve_the_average_and_resume_it(dataset, tmp_path, one_thread):
    import shutil

    from safetensors.torch import load_file

    from policy.inference import load_policy
    from policy.inference.checkpoint_files import resolve_checkpoint

    def run(out: Path, resume: bool = False):
        config = TrainConfig(datasets=(str(dataset),), out=str(out), steps=4, save_every=2, ema_decay=0.9, **FAST)
        return train(config, resume=resume, given={"out": str(out)} if resume else None, progress=False)

    whole = tmp_path / "whole"
    run(whole)
    final = ckpt.open_checkpoint(ckpt.latest_checkpoint(whole))
    assert final.meta["model"] == "ema" and final.model_dir.name == "model" and final.averaged_dir is not None
    assert resolve_checkpoint(whole).model_dir == final.averaged_dir  # rollouts act with the average
    averaged = load_file(str(final.averaged_dir / "model.safetensors"))
    trained = load_file(str(final.model_dir / "model.safetensors"))
    assert averaged.keys() == trained.keys()
    moved = [k for k in trained if not torch.equal(trained[k], averaged[k])]
    frozen = [k for k in moved if "embed_tokens" in k or k == "lm_head.weight"]
    assert moved and not frozen  # the token embedding is frozen from scratch: identical in both

    resumed = tmp_path / "resumed"
    run(resumed)
    shutil.rmtree(resumed / ckpt.CHECKPOINTS / "step_000004")  # as if killed after the step-2 save
    run(resumed, resume=True)
    again = load_file(str(ckpt.open_checkpoint(ckpt.latest_checkpoint(resumed)).averaged_dir / "model.safetensors"))
    for key in averaged:
        torch.testing.assert_close(again[key], averaged[key], rtol=1e-5, atol=1e-6, msg=key)

    # Fine-tuning from the run (its dir or a step) starts from the average, as its rollouts act with it.
    from policy.model.weights_io import read_config
    from policy.train.trainer import _init_model

    for init in (whole, final.directory):
        start = _init_model(init, read_config(final.averaged_dir), torch.device("cpu"))
        torch.testing.assert_close(dict(start.named_parameters())[moved[0]].detach(), averaged[moved[0]])

    policy = load_policy(str(whole))
    state = np.zeros(final.meta["data_contract"]["state_dim"], dtype=np.float32)
    imgs = {c: np.zeros((32, 32, 3), np.uint8) for c in policy.cameras}
    assert np.isfinite(policy.infer({"images": imgs, "state": state, "instruction": "sort"})["actions"]).all()


@pytest.mark.timeout(600)
def test_fsdp_on_cpu_saves_resumes_and_serves_the_average(dataset, tmp_path):
    """FSDP2 on gloo is the path multi-GPU runs take: sharded weights, optimizer state and average."""
    import shutil

    from safetensors.torch import load_file

    from policy.inference import load_policy

    torchrun = Path(sys.executable).with_name("torchrun")

    def run(out: Path, resume: bool = False) -> None:
        argv = _args(dataset, out, 4, 2, batch_size=1, fsdp="on", device="cpu", ema_decay=0.9)
        cmd = [str(torchrun), "--standalone", "--nproc_per_node=2", "-m", "policy.train", *argv, "--no-progress"]
        result = subprocess.run(
            cmd + (["--resume"] if resume else []),
            cwd=REPO,
            env=subprocess_env(),
            capture_output=True,
            text=True,
            timeout=280,
        )
        assert result.returncode == 0, result.stderr[-3000:]

    whole = tmp_path / "whole"
    run(whole)
    final = ckpt.open_checkpoint(ckpt.latest_checkpoint(whole), world_size=2)
    assert final.meta["train_config"]["fsdp"] == "on" and final.averaged_dir is not None
    shards = [final.optimizer_state(r)["adamw"]["state"] for r in (0, 1)]
    trained = load_file(str(final.model_dir / "model.safetensors"))
    averaged = load_file(str(final.averaged_dir / "model.safetensors"))
    assert averaged.keys() == trained.keys()
    # Each rank saved its own shard of the optimizer state: the rows of a state add up to its parameter's.
    index, state = next((i, s) for i, s in shards[0].items() if s["exp_avg"].dim() == 2)
    rows = state["exp_avg"].shape[0] + shards[1][index]["exp_avg"].shape[0]
    assert rows in {t.shape[0] for t in trained.values() if t.dim() == 2} and state["exp_avg"].shape[0] < rows
    moved = [k for k in trained if not torch.equal(trained[k], averaged[k])]
    assert moved and not [k for k in moved if "embed_tokens" in k]  # averaged, the frozen embedding kept

    resumed = tmp_path / "moved"  # a copy of the run folder, elsewhere, killed after its step-2 save
    shutil.copytree(whole, resumed)
    shutil.rmtree(resumed / ckpt.CHECKPOINTS / "step_000004")
    run(resumed, resume=True)
    assert len(read_metrics(resumed / "metrics.jsonl")) == 4
    again = ckpt.open_checkpoint(ckpt.latest_checkpoint(resumed))
    assert again.step == 4 and again.meta["train_config"]["out"] == str(resumed)
    for name, reference in (("model", trained), ("ema", averaged)):
        folder = again.model_dir if name == "model" else again.averaged_dir
        for key, value in load_file(str(folder / "model.safetensors")).items():
            torch.testing.assert_close(value, reference[key], rtol=1e-5, atol=1e-6, msg=f"{name}: {key}")

    policy = load_policy(str(whole))
    state = np.zeros(final.meta["data_contract"]["state_dim"], dtype=np.float32)
    imgs = {c: np.zeros((32, 32, 3), np.uint8) for c in policy.cameras}
    assert np.isfinite(policy.infer({"images": imgs, "state": state, "instruction": "sort"})["actions"]).all()


def test_per_row_action_statistics_refuse_a_released_init(dataset, tmp_path):
    """A released folder's LeRobot normaliser holds one q01/q99 per dimension: fine-tuning it with
    per-row statistics would export numbers that normaliser cannot read, so the run refuses."""
    from model_fixtures import release_tensors, write_release

    from policy.model.release import NATIVE
    from policy.train.trainer import Trainer

    write_release(tmp_path / "release", NATIVE, release_tensors())
    config = TrainConfig(
        datasets=(str(dataset),), out=str(tmp_path / "run"), init=str(tmp_path / "release"), action_stats="rows", **FAST
    )
    with pytest.raises(PolicyError, match="--action-stats rows cannot fine-tune a released Wall-OSS-0.5"):
        Trainer(config, progress=False)

"""What makes the closed loop learn on a CPU: the from-scratch recipe, the frame cache, the cheap CE,
the offline action error, and a seconds-long run of the learn-loop benchmark (Wall-OSS and ACT)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import subprocess_env, tiny_dataset

from app.errors import AppError
from app.rollouts.offline_error import layout_spread, row_errors
from policy.data.augment import random_shift
from policy.train.config import RECIPES, TrainConfig
from sim import action_space as A
from sim.rotations import matrix_to_rot6d

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return tiny_dataset(tmp_path_factory.mktemp("learning_data"))


def test_recipe_follows_init_and_explicit_values_win():
    scratch = TrainConfig(datasets=("d",), out="o")
    assert (scratch.recipe, scratch.lr, scratch.freeze_embeddings, scratch.image_shift) == (
        "from-scratch",
        RECIPES["from-scratch"].lr,
        True,
        4,
    )
    tune = TrainConfig(datasets=("d",), out="o", init="/some/release")
    assert (tune.recipe, tune.lr, tune.freeze_embeddings, tune.image_shift) == ("fine-tune", 5e-5, False, 0)
    mine = TrainConfig(datasets=("d",), out="o", lr=2e-4, freeze_embeddings=False, image_shift=0)
    assert (mine.lr, mine.freeze_embeddings, mine.image_shift) == (2e-4, False, 0)
    assert (scratch.ema_decay, tune.ema_decay) == (RECIPES["from-scratch"].ema_decay, 0.0) and scratch.ema_decay > 0
    # From scratch the flow loss is on the velocity (measured: RECIPES); fine-tuning keeps the report's.
    assert (scratch.loss, tune.loss, TrainConfig(datasets=("d",), out="o", loss="action").loss) == (
        "velocity",
        "action",
        "action",
    )
    # A saved config holds the resolved values, so a resume re-creates the same run.
    assert TrainConfig.from_dict(scratch.to_dict()) == scratch
    saved_before_averaging = {k: v for k, v in scratch.to_dict().items() if k != "ema_decay"}
    assert TrainConfig.from_dict(saved_before_averaging).ema_decay == 0.0  # those runs kept no average
    saved_before_loss_recipe = {k: v for k, v in scratch.to_dict().items() if k != "loss"}
    assert TrainConfig.from_dict(saved_before_loss_recipe).loss == "action"  # the only default then
    rows = TrainConfig(datasets=("d",), out="o", action_stats="rows")
    saved_before_rows = {k: v for k, v in rows.to_dict().items() if k != "action_stats"}
    assert TrainConfig.from_dict(saved_before_rows).action_stats == "pooled"  # those runs pooled the rows
    from policy.errors import PolicyError

    with pytest.raises(PolicyError, match="image_shift must be >= 0"):
        TrainConfig(datasets=("d",), out="o", image_shift=-1)


def test_frozen_embedding_leaves_the_optimizer_and_keeps_its_values(dataset, tmp_path):
    from policy.params import optimizer_params
    from policy.train.trainer import Trainer

    cfg = TrainConfig(
        datasets=(str(dataset),),
        out=str(tmp_path / "run"),
        preset="debug",
        steps=2,
        save_every=10,
        batch_size=2,
        tokenizer_steps=5,
        mm_ratio=0.0,
        grad_share_every=0,
    )
    trainer = Trainer(cfg, progress=False)
    try:
        emb = trainer.model.decoder.embed_tokens.weight
        assert not emb.requires_grad and trainer.model.lm_head.weight is emb  # tied: both frozen
        muon, adamw = optimizer_params(trainer.model)
        assert all(p is not emb for group in adamw for p in group["params"]) and all(p is not emb for p in muon)
        before = emb.detach().clone()
        trainer.run()
        assert torch.equal(trainer.model.decoder.embed_tokens.weight, before)
    finally:
        trainer.close()


def test_frame_cache_decodes_what_lerobot_decodes(dataset):
    from policy.data.source import to_uint8_image
    from policy.train.data import open_sources

    src = open_sources([dataset])[0]
    item = src.dataset[src.episodes[0].start + 7]
    for view, img in src.images(0, 7).items():
        np.testing.assert_array_equal(img, to_uint8_image(item[src.mapping.cameras[view]]))
    assert len(src._frames) == len(src.mapping.cameras)  # one decoded episode per camera, reused
    src._frames.clear()
    src._frames_bytes, src.frame_cache_bytes = 0, 1  # over budget, the LRU keeps only the newest episode
    src.images(0, 3)
    assert len(src._frames) == 1


def test_random_shift_moves_content_by_at_most_the_shift():
    rng = np.random.default_rng(0)
    img = np.zeros((16, 16, 3), np.uint8)
    img[8, 8] = 255
    for _ in range(20):
        out = random_shift(img, 3, rng)
        y, x = np.argwhere(out[..., 0] == 255)[0]
        assert out.shape == img.shape and abs(y - 8) <= 3 and abs(x - 8) <= 3
    assert random_shift(img, 0, rng) is img


def test_action_ce_never_reads_the_text_rows():
    """The action-token CE's softmax runs over the code rows only: text rows cannot change it."""
    from model_fixtures import debug_config, make_batch

    from policy.model import WallOSS
    from policy.sequence import SequenceBuilder

    cfg = debug_config(action_vocab_size=16, num_action_tokens=4)
    torch.manual_seed(0)
    model = WallOSS(cfg).eval()
    labels = make_batch(SequenceBuilder(cfg)).labels
    h = torch.randn(*labels.shape, cfg.text.hidden_size)
    with torch.no_grad():
        act, mm = model._ce_losses(h, labels)
        model.lm_head.weight[: cfg.action_token_offset] += torch.randn(cfg.action_token_offset, cfg.text.hidden_size)
        act2, mm2 = model._ce_losses(h, labels)
    assert float(act) > 0 and torch.equal(act, act2) and not torch.equal(mm, mm2)


def test_row_errors_measure_millimetres_degrees_and_opening():
    true = np.zeros((3, A.ACTION_DIM))
    for arm in A.ARMS:
        true[:, A.ARM_SLICES[arm][1]] = A.IDENTITY_ROT6D
    pred = true.copy()
    pred[:, A.LEFT_POS] += [0.003, 0.004, 0.0]  # 5 mm
    angle = np.radians(10.0)
    rz = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    pred[:, A.RIGHT_ROT] = matrix_to_rot6d(rz)
    pred[:, A.LEFT_GRIP] = 0.25
    err = row_errors(pred, true)
    np.testing.assert_allclose(err["position_mm"][:, 0], 5.0)
    np.testing.assert_allclose(err["rotation_deg"][:, 1], 10.0, atol=1e-6)
    np.testing.assert_allclose(err["gripper"][:, 0], 0.25)
    assert err["position_mm"][:, 1].max() == 0.0 and err["rotation_deg"][:, 0].max() < 1e-5


@pytest.mark.timeout(400)
def test_layout_spread_tells_a_blind_policy_from_one_that_follows_the_layout():
    rng = np.random.default_rng(0)
    recorded = rng.normal(0.0, 0.05, (8, 4, 2, 3))  # (frames, rows, arms, xyz): 5 cm apart per axis
    recorded[:, 0] = 0.0  # every chunk starts where the robot is
    blind = np.broadcast_to(recorded.mean(0), recorded.shape) + rng.normal(0.0, 1e-4, recorded.shape)
    follows = recorded + rng.normal(0.0, 0.005, recorded.shape)
    b, f = layout_spread(blind, recorded), layout_spread(follows, recorded)
    assert b["predicted_mm"][1:].max() < 1.0 < 50.0 < b["recorded_mm"][1:].min()
    assert abs(b["correlation"][1:]).max() < 0.5 < 0.95 < f["correlation"][1:].min()
    np.testing.assert_allclose(f["predicted_mm"][1:], f["recorded_mm"][1:], rtol=0.1)
    assert np.isnan(b["correlation"][0])  # nothing to correlate with
    padded = recorded.copy()
    padded[0, 3] = np.nan  # a row past the episode's end
    assert np.isfinite(layout_spread(follows, padded)["correlation"][1:]).all()


def test_learn_loop_smoke_trains_wall_and_act_and_evaluates_both(tmp_path):
    """The benchmark end to end in seconds: 1 demo, a few steps of each policy, held-out rollouts."""
    out = tmp_path / "ll.json"
    proc = subprocess.run(
        [
            sys.executable,
            "benchmarks/learn_loop.py",
            "--smoke",
            "--policy",
            "wall",
            "act",
            "--root",
            str(tmp_path / "root"),
            "--json",
            str(out),
        ],
        cwd=REPO,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=380,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads(out.read_text())
    for policy in ("wall", "act"):
        curve = report["results"][policy]["curve"]
        assert curve and curve[-1]["step"] >= 1 and 0.0 <= curve[-1]["progress"] <= 100.0
        assert curve[-1]["chunks"]["executed"] + curve[-1]["chunks"]["rejected"] >= 1
    assert "held-out progress" in proc.stdout and (tmp_path / "root" / "learning_curve.png").stat().st_size > 1000
    # The offline action error reads both kinds of checkpoint (it used to need a Wall-OSS model).
    from app.rollouts.offline_error import offline_error

    data = tmp_path / "root" / "data" / "aloha_switch_pressing"
    for policy in ("wall", "act"):
        errors = offline_error(report["results"][policy]["run"], str(data), episodes=1, every=20)
        assert errors["frames"] >= 1 and np.isfinite(errors["rows"]["position_mm"]["median"]).all()
    # --first 1 scores the episode's start alone, the one frame where only the cameras show the layout.
    starts = offline_error(report["results"]["act"]["run"], str(data), episodes=1, every=1, first=1)
    assert starts["frames"] == 1 and starts["first"] == 1
    with pytest.raises(AppError, match="--first"):
        offline_error(report["results"]["act"]["run"], str(data), first=0)


@pytest.fixture
def learn_loop(monkeypatch):
    """The benchmark script as a module (benchmarks/ is not a package)."""
    import importlib

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    return importlib.import_module("learn_loop")


def test_the_calibration_times_the_probes_steady_steps(tmp_path, monkeypatch, learn_loop):
    """A few slow steps left in the probe's second half (cold caches, multimodal batches) must not
    shrink the budget: 10 minutes at a steady 0.25 s/step are 2,400 steps, whatever the outliers."""
    import argparse

    run = tmp_path / "runs" / "wall-co-training-action-s0"
    times = [3.0] * 10 + [0.6] * 20 + [0.25] * 24 + [1.2] * 6  # cold, warming, steady with outliers

    def fake_probe(cmd, **kwargs):
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        rows = [{"step": i + 1, "step_s": t} for i, t in enumerate(times)]
        (out / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))

    monkeypatch.setattr(learn_loop.subprocess, "run", fake_probe)
    args = argparse.Namespace(
        minutes=10.0, preset="cpu", batch_size=16, seed=0, tokenizer=None, tokenizer_steps=300,
    )  # fmt: skip
    assert len(times) == learn_loop.PROBE_STEPS
    assert learn_loop._calibrated_steps(args, "data/ds", run) == 2400


def test_a_calibrated_learn_loop_trains_with_its_probes_tokenizer(tmp_path, monkeypatch, learn_loop):
    """The calibration probe fits the tokenizer with the run's seed; the run loads that fit instead of
    fitting again. A fixed step count has no probe, so a stale probe folder is not picked up."""
    import argparse

    monkeypatch.setattr(learn_loop, "_calibrated_steps", lambda args, dataset, run: 120)
    run = tmp_path / "runs" / "wall-co-training-action-s3"
    (tmp_path / "runs" / ".wall-co-training-action-s3_probe" / "tokenizer").mkdir(parents=True)
    args = argparse.Namespace(
        steps=None, minutes=10.0, eval_every=5.0, preset="cpu", batch_size=16, seed=3, loss="action",
        tokenizer=None, tokenizer_steps=300, lr=None, strategy="co-training", ema_decay=None, action_stats=None,
        action_clip=None, rotation_clip=None,
    )  # fmt: skip

    def flag(cmd, name):
        return cmd[cmd.index(name) + 1] if name in cmd else None

    cmd = learn_loop._train_command("wall", args, "data/ds", run)
    assert flag(cmd, "--tokenizer") == str(run.parent / ".wall-co-training-action-s3_probe" / "tokenizer")
    assert (flag(cmd, "--steps"), flag(cmd, "--save-every"), "--tokenizer-steps" in cmd) == ("120", "60", False)
    args.steps = 50
    cmd = learn_loop._train_command("wall", args, "data/ds", run)
    assert (flag(cmd, "--tokenizer"), flag(cmd, "--tokenizer-steps")) == (None, "300")
    args.tokenizer = "shared/tokenizer"  # the ablations' one fit
    assert flag(learn_loop._train_command("wall", args, "data/ds", run), "--tokenizer") == "shared/tokenizer"
    assert "--ema-decay" not in cmd  # the recipe's average
    args.ema_decay = 0.0  # off, e.g. to score a run's own weights
    assert flag(learn_loop._train_command("wall", args, "data/ds", run), "--ema-decay") == "0.0"
    assert "--action-stats" not in cmd  # the recipe's
    args.action_stats = "rows"
    assert flag(learn_loop._train_command("wall", args, "data/ds", run), "--action-stats") == "rows"
    assert "--action-clip" not in cmd and "--rotation-clip" not in cmd  # the pipeline's clamp
    args.rotation_clip = 1.0
    cmd = learn_loop._train_command("wall", args, "data/ds", run)
    assert (flag(cmd, "--rotation-clip"), flag(cmd, "--action-clip")) == ("1.0", None)

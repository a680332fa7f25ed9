"""Action tokenizers: Vision-Aligned RVQ (report §2.1.2) and the FAST baseline, on synthetic smooth chunks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policy.errors import PolicyError
from policy.tokenizer import (
    PAD,
    ActionTokenizer,
    FASTTokenizer,
    ResidualVQ,
    RVQActionTokenizer,
    dct,
    idct,
    load_action_tokenizer,
    make_action_tokenizer,
    make_config,
    reconstruction_error,
    reconstruction_error_by_depth,
    smooth_chunks,
    torch_dct,
    torch_idct,
    train_rvq,
)
from policy.tokenizer.cli import main as train_main

H = 16
N_TRAIN, N_VAL = 768, 128
STEPS = 300


@pytest.fixture(scope="module", autouse=True)
def single_thread():
    # These tensors are tiny: on a shared 2-core machine, intra-op threads only spin and wait
    # (measured: 20x the CPU time of one thread for the same training run).
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def data() -> dict[str, np.ndarray]:
    return smooth_chunks(N_TRAIN + N_VAL, horizon=H, state_dim=8, visual_dim=32, seed=0)


def _split(d: dict[str, np.ndarray], part: str) -> dict[str, np.ndarray]:
    s = slice(0, N_TRAIN) if part == "train" else slice(N_TRAIN, None)
    return {k: v[s] for k, v in d.items()}


@pytest.fixture(scope="module")
def trained(data):
    tr = _split(data, "train")
    config = make_config("tiny", horizon=H, state_dim=8, visual_dim=32, next_obs_dim=8)
    torch.manual_seed(0)
    untrained = RVQActionTokenizer(config)
    tok, history = train_rvq(
        tr["actions"],
        tr["state"],
        tr["visual"],
        STEPS,
        dof_mask=tr["dof_mask"],
        next_obs=tr["next_obs"],
        config=config,
        progress=False,
        lr=3e-3,
    )
    return tok, history, untrained


@pytest.fixture(scope="module")
def fast(data):
    tr = _split(data, "train")
    return FASTTokenizer.fit(tr["actions"], tr["dof_mask"], vocab_size=512, scale=10.0)


# ----------------------------------------------------------------- DCT
def test_dct_is_orthonormal_and_matches_scipy():
    x = np.random.default_rng(0).normal(size=(3, 20, 5))
    np.testing.assert_allclose(idct(dct(x, axis=1), axis=1), x, atol=1e-12)
    np.testing.assert_allclose((dct(x, axis=1) ** 2).sum(), (x**2).sum(), rtol=1e-12)  # Parseval
    t = torch.from_numpy(x)
    np.testing.assert_allclose(torch_dct(t, dim=1).numpy(), dct(x, axis=1), atol=1e-12)
    np.testing.assert_allclose(torch_idct(torch_dct(t, dim=1), dim=1).numpy(), x, atol=1e-12)
    scipy_fft = pytest.importorskip("scipy.fft")
    np.testing.assert_allclose(dct(x, axis=1), scipy_fft.dct(x, type=2, axis=1, norm="ortho"), atol=1e-12)


# ----------------------------------------------------------------- residual VQ alone
def test_residual_vq_error_falls_with_depth_and_codes_are_in_range():
    torch.manual_seed(0)
    rvq = ResidualVQ(num_levels=4, codebook_size=16, dim=4).train()
    x = torch.randn(512, 4)
    for _ in range(20):  # k-means init on the first call, then EMA updates
        rvq(x)
    rvq.eval()
    codes = rvq(x).codes  # (512, 4)
    assert codes.shape == (512, 4) and codes.min() >= 0 and codes.max() < 16
    errors = []
    for depth in range(1, 5):
        valid = torch.zeros_like(codes, dtype=torch.bool)
        valid[:, :depth] = True
        errors.append(float((rvq.lookup(codes, valid) - x).pow(2).mean()))
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 0.5 * errors[0], errors


def test_residual_vq_straight_through_and_dead_code_restart():
    torch.manual_seed(0)
    rvq = ResidualVQ(num_levels=2, codebook_size=8, dim=3, dead_code_threshold=0.5).train()
    z = torch.randn(64, 3, requires_grad=True)
    out = rvq(z)
    (out.quantized.sum() + out.commit_loss).backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
    rvq.cluster_size[0, 3] = 0.0  # a code nobody uses
    rvq.embed[0, 3] = 1e6
    rvq(torch.randn(64, 3))
    assert rvq.embed[0, 3].abs().max() < 100.0  # re-seeded on a live residual


# ----------------------------------------------------------------- RVQ tokenizer
def test_rvq_training_reduces_reconstruction_error(trained, data):
    tok, history, untrained = trained
    val = _split(data, "val")
    first = np.mean([h["recon"] for h in history[:10]])
    last = np.mean([h["recon"] for h in history[-10:]])
    assert last < 0.7 * first, (first, last)
    err_trained = reconstruction_error(tok, val["actions"], val["dof_mask"], val["state"])
    untrained.train()
    untrained.losses(torch.from_numpy(val["actions"]), torch.from_numpy(val["dof_mask"]))  # k-means init only
    err_untrained = reconstruction_error(untrained, val["actions"], val["dof_mask"], val["state"])
    assert err_trained < 0.8 * err_untrained, (err_untrained, err_trained)
    assert all(np.isfinite(h["total"]) for h in history)


def test_rvq_error_falls_with_depth(trained, data):
    tok, _, _ = trained
    val = _split(data, "val")
    errors = reconstruction_error_by_depth(tok, val["actions"], val["dof_mask"], val["state"])
    assert len(errors) == tok.config.num_levels
    assert errors[-1] < errors[0], errors
    assert min(errors[1:]) < errors[0] * 0.98, errors


def test_rvq_code_layout_shapes_ranges_and_offsets(trained, data):
    tok, _, _ = trained
    cfg = tok.config
    val = _split(data, "val")
    actions, mask, state = (torch.from_numpy(val[k][:5]) for k in ("actions", "dof_mask", "state"))
    codes = tok.encode(actions, mask, state)
    assert tok.vocab_size == cfg.num_levels * cfg.codebook_size
    assert tok.num_tokens == cfg.num_levels * cfg.num_queries
    assert codes.shape == (5, tok.num_tokens) and codes.dtype == torch.int64
    levels = codes.reshape(5, cfg.num_levels, cfg.num_queries)  # level-major layout
    for level in range(cfg.num_levels):
        assert levels[:, level].min() >= level * cfg.codebook_size
        assert levels[:, level].max() < (level + 1) * cfg.codebook_size
    assert tok.decode(codes, state).shape == (5, H, 26)
    assert tok.decode(codes, state, horizon=24).shape == (5, 24, 26)  # other control rate, same second
    masked = tok.decode(codes, state, dof_mask=mask)
    assert (masked[~mask[:, None, :].expand_as(masked)] == 0).all()


def test_rvq_decode_tolerates_malformed_codes(trained):
    tok, _, _ = trained
    rng = np.random.default_rng(1)
    garbage = torch.from_numpy(rng.integers(-5, tok.vocab_size + 50, size=(3, tok.num_tokens)))
    for codes in (garbage, torch.full((2, tok.num_tokens), PAD), garbage[:, :3], torch.cat([garbage, garbage], 1)):
        out = tok.decode(codes, None)
        assert out.shape == (codes.shape[0], H, 26) and torch.isfinite(out).all()


def test_rvq_encode_is_deterministic_and_leaves_codebooks_alone(trained, data):
    tok, _, _ = trained
    val = _split(data, "val")
    before = tok.rvq.embed.clone()
    tok.train()  # encode must not EMA-update even if the module is in training mode
    try:
        a = tok.encode(val["actions"][:8], val["dof_mask"][:8], val["state"][:8])
        b = tok.encode(val["actions"][:8], val["dof_mask"][:8], val["state"][:8])
    finally:
        tok.eval()
    assert torch.equal(a, b) and torch.equal(before, tok.rvq.embed) and not tok.training


def test_rvq_save_load_round_trip(trained, data, tmp_path):
    tok, _, _ = trained
    val = _split(data, "val")
    tok.save(tmp_path / "rvq")
    assert sorted(p.name for p in (tmp_path / "rvq").iterdir()) == ["model.safetensors", "tokenizer.json"]
    loaded = load_action_tokenizer(tmp_path / "rvq")
    assert isinstance(loaded, RVQActionTokenizer) and isinstance(loaded, ActionTokenizer)
    assert loaded.config == tok.config
    args = (val["actions"][:16], val["dof_mask"][:16], val["state"][:16])
    codes = tok.encode(*args)
    assert torch.equal(codes, loaded.encode(*args))
    torch.testing.assert_close(tok.decode(codes, args[2]), loaded.decode(codes, args[2]))


def test_alignment_and_next_frame_losses_reach_the_encoder(data):
    torch.manual_seed(0)
    tok = make_action_tokenizer("rvq", preset="tiny", horizon=H, state_dim=8, visual_dim=32, next_obs_dim=8).train()
    b = slice(0, 32)
    batch = [torch.from_numpy(data[k][b]) for k in ("actions", "dof_mask", "state", "visual", "next_obs")]
    terms = tok.losses(*batch)
    assert {"recon", "dct", "commit", "align", "next", "total"} <= set(terms)
    assert all(torch.isfinite(v) for v in terms.values())
    for name in ("align", "next"):
        tok.zero_grad()
        tok.losses(*batch)[name].backward()
        grads = [p.grad for p in (tok.frame_in.weight, tok.queries)]
        assert all(g is not None and torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads), name
    single = tok.losses(*(t[:1] for t in batch))  # InfoNCE needs negatives: cosine fallback
    assert torch.isfinite(single["align"]) and single["align"] > 0


def test_rvq_rejects_bad_inputs(trained):
    tok, _, _ = trained
    with pytest.raises(PolicyError, match=r"\(B, H, 26\)"):
        tok.encode(torch.zeros(2, H, 7), torch.ones(2, 26, dtype=torch.bool))
    with pytest.raises(PolicyError, match="dof_mask"):
        tok.encode(torch.zeros(2, H, 26), torch.ones(3, 26, dtype=torch.bool))
    with pytest.raises(PolicyError, match="state"):
        tok.encode(torch.zeros(2, H, 26), torch.ones(2, 26, dtype=torch.bool), torch.zeros(2, 3))
    with pytest.raises(PolicyError, match="depth"):
        tok.decode(torch.zeros(1, tok.num_tokens, dtype=torch.long), depth=9)


# ----------------------------------------------------------------- FAST
def test_fast_round_trip_error_is_bounded_by_quantisation(fast, data):
    for part in ("train", "val"):
        d = _split(data, part)
        recon = fast.decode(fast.encode(d["actions"], d["dof_mask"]))
        mse = float(((recon - torch.from_numpy(d["actions"])) ** 2).mean())
        # Orthonormal DCT: rounding error <= 0.5/scale per coefficient, so mean squared <= 0.25/scale^2.
        assert mse <= 0.25 / fast.scale**2, (part, mse)
        assert mse > 0  # it is lossy: the bound is not trivially met by a copy
    assert reconstruction_error(fast, d["actions"], d["dof_mask"]) <= 0.25 / fast.scale**2


def test_fast_bpe_compresses(fast, data):
    d = _split(data, "val")
    tokens = fast.tokens_per_chunk(d["actions"], d["dof_mask"])
    raw_symbols = H * 26
    assert tokens.max() <= fast.num_tokens
    assert tokens.mean() < 0.5 * raw_symbols, tokens.mean()
    all_active = np.ones_like(d["dof_mask"])  # no free zeros from masked DoFs: still compresses
    dense = fast.tokens_per_chunk(d["actions"] * all_active[:, None, :], all_active)
    assert dense.mean() < raw_symbols, dense.mean()


def test_fast_decode_of_garbage_returns_the_right_shape(fast):
    rng = np.random.default_rng(0)
    cases = [
        torch.from_numpy(rng.integers(-10, fast.vocab_size + 100, size=(4, fast.num_tokens))),
        torch.full((2, fast.num_tokens), PAD),
        torch.from_numpy(rng.integers(0, fast.vocab_size, size=(3, 5 * fast.num_tokens))),  # far too long
        torch.zeros(2, 1, dtype=torch.long),
    ]
    for codes in cases:
        out = fast.decode(codes)
        assert out.shape == (codes.shape[0], H, 26) and torch.isfinite(out).all()
    assert (fast.decode(cases[1]) == 0).all()  # nothing valid decodes to the zero chunk


def test_fast_truncation_keeps_low_frequencies(data):
    d = _split(data, "train")
    full = FASTTokenizer.fit(d["actions"], d["dof_mask"], vocab_size=512, scale=10.0)
    short = FASTTokenizer.fit(d["actions"], d["dof_mask"], vocab_size=512, scale=10.0, max_tokens=8)
    e_full = reconstruction_error(full, d["actions"][:64], d["dof_mask"][:64])
    e_short = reconstruction_error(short, d["actions"][:64], d["dof_mask"][:64])
    signal = float((d["actions"][:64] ** 2).sum() / (d["dof_mask"][:64].sum() * H))
    assert e_full < e_short < signal  # the kept prefix still carries the coarse motion


def test_fast_save_load_round_trip(fast, data, tmp_path):
    d = _split(data, "val")
    fast.save(tmp_path / "fast")
    assert sorted(p.name for p in (tmp_path / "fast").iterdir()) == ["bpe.json", "tokenizer.json"]
    loaded = load_action_tokenizer(tmp_path / "fast")
    assert isinstance(loaded, FASTTokenizer) and isinstance(loaded, ActionTokenizer)
    codes = fast.encode(d["actions"], d["dof_mask"])
    assert torch.equal(codes, loaded.encode(d["actions"], d["dof_mask"]))
    assert loaded.vocab_size == fast.vocab_size and loaded.num_tokens == fast.num_tokens


def test_fast_rejects_bad_fit_arguments(data):
    d = _split(data, "train")
    with pytest.raises(PolicyError, match="vocab_size"):
        FASTTokenizer.fit(d["actions"], d["dof_mask"], vocab_size=4, scale=10.0)
    with pytest.raises(PolicyError, match="scale"):
        FASTTokenizer.fit(d["actions"], d["dof_mask"], scale=0.0)


# ----------------------------------------------------------------- registry and CLI
def test_registry_errors_list_valid_choices(tmp_path):
    with pytest.raises(PolicyError, match=r"\['fast', 'rvq'\]"):
        make_action_tokenizer("vqvae")
    with pytest.raises(PolicyError, match="valid presets"):
        make_action_tokenizer("rvq", preset="huge")
    with pytest.raises(PolicyError, match="valid fields"):
        make_action_tokenizer("rvq", levels=3)
    with pytest.raises(PolicyError, match="accepted"):
        make_action_tokenizer("fast", scale=10.0)  # FAST needs data to fit
    with pytest.raises(PolicyError, match="tokenizer.json"):
        load_action_tokenizer(tmp_path)
    (tmp_path / "tokenizer.json").write_text(json.dumps({"kind": "vqvae"}))
    with pytest.raises(PolicyError, match="valid kinds"):
        load_action_tokenizer(tmp_path)


def test_train_entry_point_reports_error_by_depth(data, tmp_path, capsys):
    d = {k: v[:128] for k, v in data.items()}
    np.savez(tmp_path / "chunks.npz", **d)
    out = tmp_path / "tok"
    rc = train_main(
        [
            "--data",
            str(tmp_path / "chunks.npz"),
            "--out",
            str(out),
            "--steps",
            "5",
            "--preset",
            "tiny",
            "--levels",
            "3",
            "--batch-size",
            "16",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert printed.count("RVQ depth") == 3
    report = json.loads((out / "train_report.json").read_text())
    assert len(report["recon_mse_by_depth"]) == 3 and len(report["history"]) == 5
    assert load_action_tokenizer(out).config.num_levels == 3
    assert (
        train_main(
            [
                "--data",
                str(tmp_path / "chunks.npz"),
                "--out",
                str(tmp_path / "fast"),
                "--tokenizer",
                "fast",
                "--vocab-size",
                "512",
            ]
        )
        == 0
    )
    assert "FAST" in capsys.readouterr().out
    assert isinstance(load_action_tokenizer(tmp_path / "fast"), FASTTokenizer)
    assert train_main(["--data", str(tmp_path / "missing.npz"), "--out", str(out)]) == 2
    assert ".npz" in capsys.readouterr().err


def test_documented_command_runs_the_entry_point():
    import subprocess
    import sys
    from pathlib import Path

    result = subprocess.run(
        [sys.executable, "-m", "policy.tokenizer", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: python -m policy.tokenizer ") and "--tokenizer {rvq,fast}" in result.stdout

"""The Vision-Aligned RVQ action tokenizer (report §2.1.2): encoder -> residual VQ -> decoder.

Encoder: each frame of a delta-action chunk (values and DoF-mask flags) is embedded at its
normalised time; ``num_queries`` learned latent queries, shifted by the state (observation)
embedding, cross-attend over those frame embeddings and the state token. The latents are projected
to ``code_dim`` and quantised by ``num_levels`` residual codebooks. Decoder: per-frame queries
(normalised time + state) cross-attend over the quantised latents and the state token and emit
the (B, H, 26) chunk. Time is normalised to the chunk, so chunks of different frame counts
(one-second horizons at different control rates) share the same latent meaning.

Code layout, which the VLA model relies on:
  * ``vocab_size = num_levels * codebook_size``; level ``l``'s codes are ``l * codebook_size + k``
    so the levels never share an id;
  * a row of ``num_tokens = num_levels * num_queries`` codes is level-major: all queries' level-0
    codes, then level 1, ... A prefix of the row therefore decodes to a coarser chunk.
Auxiliary heads (built only when the config names their input sizes): a projection pair for
visual-action alignment and a next-observation predictor.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from policy.errors import PolicyError
from policy.tokenizer.base import ACTION_DIM, PAD, check_chunk, check_codes, read_meta, write_meta
from policy.tokenizer.losses import alignment_loss, dct_l1, masked_mse, next_frame_loss
from policy.tokenizer.rvq import ResidualVQ, RVQOutput

WEIGHTS_FILE = "model.safetensors"


@dataclass(frozen=True)
class RVQConfig:
    horizon: int = 30  # default decode horizon (frames per chunk)
    state_dim: int = 0  # 0: the tokenizer ignores the state
    visual_dim: int = 0  # 0: no visual-action alignment head
    next_obs_dim: int = 0  # 0: no next-frame prediction head
    dim: int = 128
    heads: int = 4
    encoder_layers: int = 2
    decoder_layers: int = 2
    num_queries: int = 4
    num_levels: int = 4
    codebook_size: int = 256
    code_dim: int = 32
    time_features: int = 16
    align_dim: int = 64
    ema_decay: float = 0.99
    dead_code_threshold: float = 0.05
    kmeans_iters: int = 10
    quantizer_dropout: float = 0.5  # chance a training step decodes from a random number of levels
    state_dropout: float = 0.1  # chance a training chunk sees the learned "no state" embedding
    align_temperature: float = 0.1
    w_recon: float = 1.0
    w_dct: float = 0.5
    w_commit: float = 0.25
    w_align: float = 0.1
    w_next: float = 0.1

    def __post_init__(self) -> None:
        positive = (
            "horizon",
            "dim",
            "heads",
            "encoder_layers",
            "decoder_layers",
            "num_queries",
            "num_levels",
            "codebook_size",
            "code_dim",
            "time_features",
            "align_dim",
        )
        bad = [f"{n}={getattr(self, n)}" for n in positive if getattr(self, n) < 1]
        bad += [f"{n}={getattr(self, n)}" for n in ("state_dim", "visual_dim", "next_obs_dim") if getattr(self, n) < 0]
        if self.horizon < 2:
            bad.append(f"horizon={self.horizon} (needs >= 2)")
        if self.dim % self.heads:
            bad.append(f"dim={self.dim} not divisible by heads={self.heads}")
        if not 0.0 < self.ema_decay < 1.0:
            bad.append(f"ema_decay={self.ema_decay} (needs 0 < decay < 1)")
        if bad:
            raise PolicyError(f"invalid RVQConfig: {', '.join(bad)}")


RVQ_PRESETS: dict[str, RVQConfig] = {
    "base": RVQConfig(),
    "small": RVQConfig(dim=64, encoder_layers=1, decoder_layers=2, codebook_size=128, code_dim=16),
    "tiny": RVQConfig(
        dim=32, heads=2, encoder_layers=1, decoder_layers=1, codebook_size=32, code_dim=8, time_features=8, align_dim=16
    ),
}


def make_config(preset: str = "base", **overrides: Any) -> RVQConfig:
    """A preset from :data:`RVQ_PRESETS` with some fields replaced."""
    if preset not in RVQ_PRESETS:
        raise PolicyError(f"unknown RVQ preset {preset!r}; valid presets: {sorted(RVQ_PRESETS)}")
    fields = {f.name for f in dataclasses.fields(RVQConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise PolicyError(f"unknown RVQConfig field(s) {unknown}; valid fields: {sorted(fields)}")
    return dataclasses.replace(RVQ_PRESETS[preset], **overrides)


@contextmanager
def eval_mode(module: nn.Module) -> Iterator[None]:
    was_training = module.training
    module.eval()
    try:
        yield
    finally:
        module.train(was_training)


class TimeEmbedding(nn.Module):
    """Frame ``i`` of ``h`` at normalised time ``(i + 0.5) / h`` through a cosine (DCT) basis."""

    def __init__(self, features: int, dim: int) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.arange(features, dtype=torch.float32) * math.pi, persistent=False)
        self.proj = nn.Linear(features, dim)

    def forward(self, h: int) -> torch.Tensor:  # (h, dim)
        t = (torch.arange(h, device=self.freqs.device, dtype=torch.float32) + 0.5) / h
        return self.proj(torch.cos(t[:, None] * self.freqs[None]))


def cross_attention_stack(cfg: RVQConfig, layers: int) -> nn.TransformerDecoder:
    """Queries self-attend, then cross-attend to a memory; pre-norm for stable small-batch training."""
    layer = nn.TransformerDecoderLayer(cfg.dim, cfg.heads, 4 * cfg.dim, dropout=0.0, batch_first=True, norm_first=True)
    return nn.TransformerDecoder(layer, layers)


@dataclass
class TokenizerForward:
    recon: torch.Tensor  # (B, H, 26)
    latent: torch.Tensor  # (B, Q, code_dim) encoder output before quantisation
    quant: RVQOutput  # quantized (B, Q, code_dim), codes (B, Q, L)
    obs: torch.Tensor  # (B, dim) state embedding used on both sides


class RVQActionTokenizer(nn.Module):
    kind: ClassVar[str] = "rvq"

    def __init__(self, config: RVQConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.frame_in = nn.Linear(2 * ACTION_DIM, cfg.dim)
        self.enc_time = TimeEmbedding(cfg.time_features, cfg.dim)
        self.state_in = nn.Linear(cfg.state_dim, cfg.dim) if cfg.state_dim else None
        self.no_state = nn.Parameter(torch.zeros(cfg.dim))
        self.queries = nn.Parameter(torch.randn(cfg.num_queries, cfg.dim))
        self.encoder = cross_attention_stack(cfg, cfg.encoder_layers)
        self.to_code = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.code_dim))
        self.rvq = ResidualVQ(
            cfg.num_levels, cfg.codebook_size, cfg.code_dim, cfg.ema_decay, cfg.dead_code_threshold, cfg.kmeans_iters
        )
        self.from_code = nn.Linear(cfg.code_dim, cfg.dim)
        self.latent_pos = nn.Parameter(torch.randn(cfg.num_queries, cfg.dim))
        self.dec_time = TimeEmbedding(cfg.time_features, cfg.dim)
        self.decoder = cross_attention_stack(cfg, cfg.decoder_layers)
        self.to_action = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, ACTION_DIM))
        flat = cfg.num_queries * cfg.code_dim
        self.action_align = nn.Linear(flat, cfg.align_dim) if cfg.visual_dim else None
        self.visual_align = (
            nn.Sequential(nn.LayerNorm(cfg.visual_dim), nn.Linear(cfg.visual_dim, cfg.align_dim))
            if cfg.visual_dim
            else None
        )
        self.next_head = (
            nn.Sequential(nn.Linear(flat + cfg.dim, cfg.dim), nn.GELU(), nn.Linear(cfg.dim, cfg.next_obs_dim))
            if cfg.next_obs_dim
            else None
        )
        # Normalisation statistics, fitted by train_rvq and saved with the weights.
        self.register_buffer("state_mean", torch.zeros(cfg.state_dim))
        self.register_buffer("state_std", torch.ones(cfg.state_dim))
        self.register_buffer("next_mean", torch.zeros(cfg.next_obs_dim))
        self.register_buffer("next_std", torch.ones(cfg.next_obs_dim))

    # ----------------------------------------------------------------- protocol
    @property
    def vocab_size(self) -> int:
        return self.config.num_levels * self.config.codebook_size

    @property
    def num_tokens(self) -> int:
        return self.config.num_levels * self.config.num_queries

    @property
    def device(self) -> torch.device:
        return self.no_state.device

    @torch.no_grad()
    def encode(self, actions: torch.Tensor, dof_mask: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """(B, H, 26) normalised delta actions -> (B, num_tokens) codes in [0, vocab_size), level-major."""
        actions, dof_mask = check_chunk(actions, dof_mask)
        out_device = actions.device
        with eval_mode(self):
            obs = self.embed_state(state, actions.shape[0])
            latent = self.encode_latent(actions.to(self.device), dof_mask.to(self.device), obs)
            codes = self.rvq(latent).codes  # (B, Q, L)
        return self.flatten_codes(codes).to(out_device)

    @torch.no_grad()
    def decode(
        self,
        codes: torch.Tensor,
        state: torch.Tensor | None = None,
        horizon: int | None = None,
        dof_mask: torch.Tensor | None = None,
        depth: int | None = None,
    ) -> torch.Tensor:
        """(B, T) codes -> (B, horizon, 26) actions using the first ``depth`` levels (default all).

        Rows shorter than ``num_tokens`` are padded, longer ones truncated; a PAD or an id outside
        its level's range contributes nothing, so malformed model output still decodes.
        """
        codes = check_codes(codes, self.num_tokens)
        out_device = codes.device
        horizon = self.config.horizon if horizon is None else int(horizon)
        if horizon < 2:
            raise PolicyError(f"horizon must be >= 2, got {horizon}")
        depth = self.config.num_levels if depth is None else int(depth)
        if not 1 <= depth <= self.config.num_levels:
            raise PolicyError(f"depth must be in 1..{self.config.num_levels}, got {depth}")
        local, valid = self.unflatten_codes(codes.to(self.device))  # (B, Q, L) each
        valid[..., depth:] = False
        with eval_mode(self):
            obs = self.embed_state(state, codes.shape[0])
            actions = self.decode_latent(self.rvq.lookup(local, valid), obs, horizon)
        if dof_mask is not None:
            actions = actions * torch.as_tensor(dof_mask, device=actions.device)[:, None, :].to(actions.dtype)
        return actions.to(out_device)

    def flatten_codes(self, codes: torch.Tensor) -> torch.Tensor:
        """(B, Q, L) level-local indices -> (B, L*Q) offset ids, level-major."""
        offsets = torch.arange(self.config.num_levels, device=codes.device) * self.config.codebook_size  # (L,)
        return (codes + offsets).transpose(1, 2).reshape(codes.shape[0], -1)

    def unflatten_codes(self, codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T) offset ids -> (B, Q, L) level-local indices and a validity mask."""
        cfg = self.config
        b, t = codes.shape
        if t < self.num_tokens:
            codes = torch.cat([codes, codes.new_full((b, self.num_tokens - t), PAD)], 1)
        grid = codes[:, : self.num_tokens].reshape(b, cfg.num_levels, cfg.num_queries).transpose(1, 2)  # (B, Q, L)
        offsets = torch.arange(cfg.num_levels, device=codes.device) * cfg.codebook_size  # (L,)
        local = grid - offsets
        valid = (local >= 0) & (local < cfg.codebook_size)
        return local, valid

    # ----------------------------------------------------------------- network
    def embed_state(self, state: torch.Tensor | None, batch: int, drop: bool = False) -> torch.Tensor:
        """(B, S) raw state -> (B, dim); unconditioned tokenizers (state_dim=0) ignore the state."""
        no_state = self.no_state[None].expand(batch, -1)
        if self.state_in is None or state is None:
            return no_state
        state = torch.as_tensor(state, dtype=torch.float32, device=self.device)
        if state.shape != (batch, self.config.state_dim):
            raise PolicyError(
                f"state must have shape (B, {self.config.state_dim}) = "
                f"{(batch, self.config.state_dim)}, got {tuple(state.shape)}"
            )
        obs = self.state_in((state - self.state_mean) / self.state_std)
        if drop and self.config.state_dropout > 0:
            keep = torch.rand(batch, 1, device=obs.device) >= self.config.state_dropout
            obs = torch.where(keep, obs, no_state)
        return obs

    def encode_latent(self, actions: torch.Tensor, dof_mask: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """(B, H, 26), (B, 26), (B, dim) -> (B, Q, code_dim) continuous latents."""
        b, h, _ = actions.shape
        m = dof_mask.to(actions.dtype)[:, None, :].expand(-1, h, -1)  # (B, H, 26)
        frames = self.frame_in(torch.cat([actions * m, m], -1)) + self.enc_time(h)  # (B, H, dim)
        memory = torch.cat([obs[:, None], frames], 1)  # (B, 1+H, dim)
        queries = self.queries[None].expand(b, -1, -1) + obs[:, None]  # (B, Q, dim)
        return self.to_code(self.encoder(queries, memory))

    def decode_latent(self, quantized: torch.Tensor, obs: torch.Tensor, horizon: int) -> torch.Tensor:
        """(B, Q, code_dim), (B, dim) -> (B, horizon, 26)."""
        b = quantized.shape[0]
        memory = torch.cat([obs[:, None], self.from_code(quantized) + self.latent_pos[None]], 1)  # (B, 1+Q, dim)
        queries = self.dec_time(horizon)[None].expand(b, -1, -1) + obs[:, None]  # (B, H, dim)
        return self.to_action(self.decoder(queries, memory))

    def forward(
        self,
        actions: torch.Tensor,
        dof_mask: torch.Tensor,
        state: torch.Tensor | None = None,
        num_levels: int | None = None,
    ) -> TokenizerForward:
        obs = self.embed_state(state, actions.shape[0], drop=self.training)
        latent = self.encode_latent(actions, dof_mask, obs)
        quant = self.rvq(latent, num_levels)
        return TokenizerForward(self.decode_latent(quant.quantized, obs, actions.shape[1]), latent, quant, obs)

    # ----------------------------------------------------------------- training objectives
    def losses(
        self,
        actions: torch.Tensor,
        dof_mask: torch.Tensor,
        state: torch.Tensor | None = None,
        visual: torch.Tensor | None = None,
        next_obs: torch.Tensor | None = None,
        num_levels: int | None = None,
    ) -> dict[str, torch.Tensor]:
        """Every objective of §2.1.2 that the inputs allow, their weighted ``total``, and ``perplexity``.

        ``perplexity`` is a diagnostic, not a loss: the mean over levels of exp(entropy) of the
        batch's code histogram (``codebook_size`` means every code is used equally).
        """
        cfg = self.config
        out = self(actions, dof_mask, state, num_levels)
        target = actions * dof_mask[:, None, :].to(actions.dtype)
        terms = {
            "recon": masked_mse(out.recon, target, dof_mask),
            "dct": dct_l1(out.recon, target, dof_mask),
            "commit": out.quant.commit_loss,
        }
        weights = {"recon": cfg.w_recon, "dct": cfg.w_dct, "commit": cfg.w_commit}
        flat = out.quant.quantized.flatten(1)  # (B, Q*code_dim), straight-through to the encoder
        if visual is not None:
            if self.action_align is None or self.visual_align is None:
                raise PolicyError("visual features given but this tokenizer was built with visual_dim=0")
            terms["align"] = alignment_loss(self.action_align(flat), self.visual_align(visual), cfg.align_temperature)
            weights["align"] = cfg.w_align
        if next_obs is not None:
            if self.next_head is None:
                raise PolicyError("next_obs given but this tokenizer was built with next_obs_dim=0")
            pred = self.next_head(torch.cat([flat, out.obs], -1))
            terms["next"] = next_frame_loss(pred, (next_obs - self.next_mean) / self.next_std)
            weights["next"] = cfg.w_next
        terms["total"] = sum(weights[k] * terms[k] for k in weights)
        terms["perplexity"] = out.quant.perplexity.mean().detach()
        return terms

    # ----------------------------------------------------------------- persistence
    @classmethod
    def from_config(cls, preset: str = "base", **overrides: Any) -> RVQActionTokenizer:
        """An untrained tokenizer from a named preset with some fields replaced."""
        return cls(make_config(preset, **overrides))

    def save(self, directory: str | os.PathLike[str]) -> Path:
        out = write_meta(directory, {"kind": self.kind, "format": 1, "config": dataclasses.asdict(self.config)})
        save_file({k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}, str(out / WEIGHTS_FILE))
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike[str], device: str | torch.device = "cpu") -> RVQActionTokenizer:
        meta = read_meta(directory, cls.kind)
        config = make_config("base", **meta.get("config", {}))
        weights = Path(directory) / WEIGHTS_FILE
        if not weights.is_file():
            raise PolicyError(f"missing {WEIGHTS_FILE} in {str(directory)!r}")
        model = cls(config)
        try:
            model.load_state_dict(load_file(str(weights)), strict=True)
        except RuntimeError as err:
            raise PolicyError(f"{weights} does not match its tokenizer.json config: {err}") from err
        return model.to(device).eval()

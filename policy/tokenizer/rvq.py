"""Residual vector quantisation with EMA codebooks, k-means initialisation and dead-code restarts.

Level 0 quantises the latent, each later level quantises what the previous levels left over, so
early levels carry the coarse motion and later ones the residual corrections; decoding the sum of
the first ``d`` levels gives a depth-``d`` approximation. Codebooks are not trained by gradients:
each code tracks an exponential moving average of the vectors assigned to it (more stable than a
codebook loss), the encoder gets gradients through the straight-through estimator, and the
commitment loss keeps encoder outputs near their codes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class RVQOutput:
    quantized: torch.Tensor  # (..., D) sum of the used levels, straight-through to the input
    codes: torch.Tensor  # (..., L) int64 per-level code indices in [0, K)
    commit_loss: torch.Tensor  # scalar
    perplexity: torch.Tensor  # (L,) exp(entropy) of each level's code histogram in this batch


def nearest_code(x: torch.Tensor, embed: torch.Tensor) -> torch.Tensor:
    """Index of the closest row of ``embed`` (K, D) for each row of ``x`` (N, D)."""
    dist = x.pow(2).sum(1, keepdim=True) - 2.0 * x @ embed.t() + embed.pow(2).sum(1)[None]  # (N, K)
    return dist.argmin(1)


def kmeans(x: torch.Tensor, k: int, iters: int) -> torch.Tensor:
    """Lloyd's k-means on (N, D) points; centres start at random points (repeated when N < k)."""
    n = x.shape[0]
    start = torch.randperm(n, device=x.device)[:k] if n >= k else torch.randint(n, (k,), device=x.device)
    centres = x[start].clone()  # (k, D)
    for _ in range(iters):
        assign = nearest_code(x, centres)
        counts = torch.bincount(assign, minlength=k)  # (k,)
        sums = torch.zeros_like(centres).index_add_(0, assign, x)
        used = counts > 0
        centres[used] = sums[used] / counts[used, None].to(x.dtype)
    return centres


class ResidualVQ(nn.Module):
    def __init__(
        self,
        num_levels: int,
        codebook_size: int,
        dim: int,
        decay: float = 0.99,
        dead_code_threshold: float = 0.05,
        kmeans_iters: int = 10,
        eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.num_levels, self.codebook_size, self.dim = num_levels, codebook_size, dim
        self.decay, self.dead_code_threshold = decay, dead_code_threshold
        self.kmeans_iters, self.eps = kmeans_iters, eps
        self.register_buffer("embed", torch.zeros(num_levels, codebook_size, dim))  # (L, K, D)
        self.register_buffer("embed_avg", torch.zeros(num_levels, codebook_size, dim))  # (L, K, D)
        self.register_buffer("cluster_size", torch.zeros(num_levels, codebook_size))  # (L, K) EMA usage
        self.register_buffer("initted", torch.zeros(num_levels, dtype=torch.bool))  # (L,)

    def forward(self, z: torch.Tensor, num_used: int | None = None) -> RVQOutput:
        """Quantise ``z`` (..., D) with all levels; output the sum of the first ``num_used`` levels.

        Every level is still assigned (and, in training, EMA-updated) so deeper codebooks keep
        learning while quantiser dropout trains the decoder on shallow sums.
        """
        used = self.num_levels if num_used is None else num_used
        flat = z.reshape(-1, self.dim)  # (N, D)
        residual = flat
        total = torch.zeros_like(flat)
        codes, commit = [], flat.new_zeros(())
        for level in range(self.num_levels):
            target = residual.detach().float()
            if self.training:
                self._maybe_init(level, target)
            idx = nearest_code(target, self.embed[level])  # (N,)
            q = self.embed[level][idx].to(flat.dtype)  # (N, D)
            commit = commit + (residual - q.detach()).pow(2).mean()
            if self.training:
                self._ema_update(level, target, idx)
            if level < used:
                total = total + q
            residual = residual - q.detach()
            codes.append(idx)
        quantized = flat + (total - flat).detach()  # straight-through: identity gradient to z
        stacked = torch.stack(codes, -1)  # (N, L)
        return RVQOutput(
            quantized=quantized.reshape(z.shape),
            codes=stacked.reshape(*z.shape[:-1], self.num_levels),
            commit_loss=commit,
            perplexity=self._perplexity(stacked),
        )

    def _perplexity(self, codes: torch.Tensor) -> torch.Tensor:
        counts = torch.stack([torch.bincount(c, minlength=self.codebook_size) for c in codes.t()]).float()  # (L, K)
        p = counts / counts.sum(1, keepdim=True).clamp_min(1.0)
        return torch.exp(-(p * torch.log(p.clamp_min(1e-12))).sum(1))

    def lookup(self, codes: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Sum the code vectors of (..., L) indices; entries where ``valid`` is False contribute zero."""
        if valid is None:
            valid = torch.ones_like(codes, dtype=torch.bool)
        safe = torch.where(valid, codes, torch.zeros_like(codes)).clamp(0, self.codebook_size - 1)
        levels = torch.arange(self.num_levels, device=codes.device).expand_as(safe)
        vecs = self.embed[levels, safe]  # (..., L, D)
        return (vecs * valid[..., None].to(vecs.dtype)).sum(-2)

    @torch.no_grad()
    def _maybe_init(self, level: int, x: torch.Tensor) -> None:
        if self.initted[level]:
            return
        centres = kmeans(x, self.codebook_size, self.kmeans_iters)
        self.embed[level] = centres
        self.embed_avg[level] = centres
        self.cluster_size[level] = 1.0
        self.initted[level] = True

    @torch.no_grad()
    def _ema_update(self, level: int, x: torch.Tensor, idx: torch.Tensor) -> None:
        k = self.codebook_size
        counts = torch.bincount(idx, minlength=k).to(x.dtype)  # (K,)
        sums = torch.zeros(k, self.dim, device=x.device, dtype=x.dtype).index_add_(0, idx, x)  # (K, D)
        self.cluster_size[level].mul_(self.decay).add_(counts, alpha=1 - self.decay)
        self.embed_avg[level].mul_(self.decay).add_(sums, alpha=1 - self.decay)
        size = self.cluster_size[level]
        n = size.sum()
        smoothed = (size + self.eps) / (n + k * self.eps) * n  # Laplace smoothing keeps rare codes finite
        self.embed[level] = self.embed_avg[level] / smoothed[:, None]
        self._restart_dead(level, x)

    @torch.no_grad()
    def _restart_dead(self, level: int, x: torch.Tensor) -> None:
        # A code nobody picks never moves under EMA; re-seeding it on a live residual puts it back to work.
        dead = self.cluster_size[level] < self.dead_code_threshold
        n_dead = int(dead.sum())
        if n_dead == 0:
            return
        picks = x[torch.randint(x.shape[0], (n_dead,), device=x.device)]
        self.embed[level, dead] = picks
        self.embed_avg[level, dead] = picks
        self.cluster_size[level, dead] = 1.0

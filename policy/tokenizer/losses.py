"""The RVQ tokenizer's training objectives (report §2.1.2), each a small function of tensors.

Masks are the per-chunk DoF masks (B, 26): dimensions a robot lacks never contribute to a loss.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from policy.tokenizer.dct import torch_dct


def _frame_mask(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return mask[:, None, :].to(like.dtype).expand_as(like)  # (B, H, A)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the active DoFs of (B, H, A) chunks."""
    m = _frame_mask(mask, pred)
    return ((pred - target).pow(2) * m).sum() / m.sum().clamp_min(1.0)


def dct_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Frequency-weighted L1 between the temporal DCTs of (B, H, A) chunks.

    An orthonormal DCT preserves energy, so an MSE here would just repeat the time-domain loss.
    L1 penalises the many small spurious high-frequency coefficients that jitter produces, and the
    weight rising with frequency (1 at DC, 2 at Nyquist) pushes reconstructions toward smoothness.
    """
    diff = (torch_dct(pred, dim=1) - torch_dct(target, dim=1)).abs()  # (B, H, A)
    h = pred.shape[1]
    weight = 1.0 + torch.arange(h, device=pred.device, dtype=pred.dtype) / max(h - 1, 1)  # (H,)
    m = _frame_mask(mask, pred) * weight[None, :, None]
    return (diff * m).sum() / m.sum().clamp_min(1.0)


def info_nce(action_emb: torch.Tensor, visual_emb: torch.Tensor, temperature: float) -> torch.Tensor:
    """Symmetric InfoNCE between matched (B, P) action and visual embeddings (row i matches row i)."""
    a = F.normalize(action_emb, dim=-1)
    v = F.normalize(visual_emb, dim=-1)
    logits = a @ v.t() / temperature  # (B, B)
    labels = torch.arange(a.shape[0], device=a.device)
    return 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.t(), labels))


def cosine_alignment(action_emb: torch.Tensor, visual_emb: torch.Tensor) -> torch.Tensor:
    """1 - mean cosine similarity; the fallback when a batch has a single pair (InfoNCE is then 0)."""
    return 1.0 - F.cosine_similarity(action_emb, visual_emb, dim=-1).mean()


def alignment_loss(action_emb: torch.Tensor, visual_emb: torch.Tensor, temperature: float) -> torch.Tensor:
    if action_emb.shape[0] < 2:
        return cosine_alignment(action_emb, visual_emb)
    return info_nce(action_emb, visual_emb, temperature)


def next_frame_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE between the predicted and the observed next observation features (B, F), both normalised."""
    return (pred - target).pow(2).mean()

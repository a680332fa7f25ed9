"""The batch format shared by the sequence builder (producer) and the model (consumer).

One row per sample. The VL stream holds the chat sequence (system, images, instruction,
proprioception, assistant header, discrete action tokens or a text answer), right-padded to L.
The noisy continuous action tokens are not stored: the model builds them from ``actions`` as a
second stream of H tokens that sits logically right after each row's prefix.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import IntEnum

import torch


class TokenType(IntEnum):
    """What a VL-stream token is. All of them go through the VL expert."""

    TEXT = 0
    IMAGE = 1
    PROPRIO = 2
    ACTION_AR = 3  # discrete action code (vocabulary id = action_token_offset + code)


IGNORE_INDEX = -100


@dataclass
class Batch:
    """Tensors for one step; ``B`` samples, ``L`` VL tokens, ``H`` action frames, ``A`` = 26 DoF.

    input_ids       (B, L) long   token ids, pad = SpecialTokens.pad
    token_types     (B, L) long   TokenType values
    attention_mask  (B, L) bool   True for real (non-padding) tokens
    position_ids    (3, B, L) long  M-RoPE (t, h, w) positions per Qwen2.5-VL
    flow_position   (B,) long     first position of the flow tokens (= 1 + last non-AR prefix position)
    labels          (B, L) long   target id at each position (-100 = no loss); the loss at
                                  position i is predicted from position i-1
    pixel_values    (N, patch_dim) float  flattened patches of all images of the batch, in order
    image_grid_thw  (I, 3) long   (t, h, w) patch grid per image
    actions         (B, H, A) float  normalised action chunk (zeros where absent)
    action_mask     (B, H) bool   valid frames (all False for multimodal samples)
    dof_mask        (B, A) bool   DoFs this embodiment has
    """

    input_ids: torch.Tensor
    token_types: torch.Tensor
    attention_mask: torch.Tensor
    position_ids: torch.Tensor
    flow_position: torch.Tensor
    labels: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    actions: torch.Tensor
    action_mask: torch.Tensor
    dof_mask: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.input_ids.shape[0]

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> Batch:
        """Move every tensor; ``dtype`` applies to the float ones (pixels, actions)."""
        moved = {}
        for f in dataclasses.fields(self):
            t = getattr(self, f.name)
            cast = dtype if dtype is not None and t.is_floating_point() else None
            moved[f.name] = t.to(device=device, dtype=cast)
        return Batch(**moved)

    def replace(self, **changes: torch.Tensor) -> Batch:
        return dataclasses.replace(self, **changes)

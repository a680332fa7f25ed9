"""Sequence builder: observation + instruction (+ targets) -> tokens, in the report's action interface.

    <|im_start|>system\n{embodiment prompt}<|im_end|>\n
    <|im_start|>user\nObservation: {camera}: <|vision_start|><|image_pad|>*n<|vision_end|> ...
    Instruction: {task} Proprioception: {state as integers}<|im_end|>\n
    <|im_start|>assistant\n <action_ar tokens>   (+ the flow stream of H noisy-action tokens)

Multimodal samples end the assistant turn with a text answer + <|im_end|> instead; only answer
tokens carry CE targets. Positions follow Qwen2.5-VL's M-RoPE scheme; the flow tokens start right
after the non-discrete prefix (``flow_position``), as if the discrete action tokens were absent.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from transformers.models.qwen2_vl.image_processing_qwen2_vl import Qwen2VLImageProcessor

from policy.batch import IGNORE_INDEX, Batch, TokenType
from policy.config import WallOSSConfig
from policy.errors import PolicyError
from policy.text_tokenizer import model_text_tokenizer, resolve_text_tokenizer


@dataclass
class Sample:
    """One unpadded sequence (see ``Batch`` for the meaning of each field)."""

    input_ids: np.ndarray  # (n,)
    token_types: np.ndarray  # (n,)
    position_ids: np.ndarray  # (3, n)
    labels: np.ndarray  # (n,)
    flow_position: int
    pixel_values: torch.Tensor  # (N, patch_dim)
    image_grid_thw: torch.Tensor  # (I, 3)
    actions: np.ndarray  # (H, A)
    action_mask: np.ndarray  # (H,)
    dof_mask: np.ndarray  # (A,)


TEXT_CACHE_SIZE = 4096  # distinct prompt pieces whose token ids a builder keeps


class _Tokens:
    """Accumulates ids, types, labels and M-RoPE positions while a sequence is written."""

    def __init__(self) -> None:
        self.ids: list[int] = []
        self.types: list[int] = []
        self.labels: list[int] = []
        self.pos: list[np.ndarray] = []
        self.next_pos = 0

    def add(self, ids: Sequence[int], kind: TokenType = TokenType.TEXT, supervise: bool = False) -> None:
        n = len(ids)
        self.ids += list(ids)
        self.types += [int(kind)] * n
        self.labels += list(ids) if supervise else [IGNORE_INDEX] * n
        self.pos.append(np.broadcast_to(np.arange(self.next_pos, self.next_pos + n), (3, n)))
        self.next_pos += n

    def add_image(self, image_pad: int, grid_h: int, grid_w: int) -> None:
        """Image tokens: t = 0, (h, w) = their cell on the merged grid, offset by the running position."""
        n = grid_h * grid_w
        self.ids += [image_pad] * n
        self.types += [int(TokenType.IMAGE)] * n
        self.labels += [IGNORE_INDEX] * n
        h, w = np.meshgrid(np.arange(grid_h), np.arange(grid_w), indexing="ij")
        self.pos.append(np.stack([np.zeros(n, dtype=np.int64), h.ravel(), w.ravel()]) + self.next_pos)
        self.next_pos += max(grid_h, grid_w)

    def positions(self) -> np.ndarray:
        return np.concatenate(self.pos, axis=1) if self.pos else np.zeros((3, 0), dtype=np.int64)


def resize_longest_side(image: np.ndarray, longest: int) -> np.ndarray:
    """Scale so the longer side is ``longest`` pixels, keeping the aspect ratio. (H, W, 3) uint8."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise PolicyError(f"images must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    scale = longest / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    return cv2.resize(image, size, interpolation=interpolation)


def discretise_state(state: np.ndarray, bins: int) -> str:
    """Normalised state in [-1, 1] -> space-separated integers 0..bins-1."""
    idx = np.round((np.clip(state, -1.0, 1.0) + 1.0) / 2.0 * (bins - 1)).astype(np.int64)
    return " ".join(str(int(i)) for i in idx)


class SequenceBuilder:
    def __init__(self, config: WallOSSConfig, tokenizer=None) -> None:
        """``tokenizer``: a tokenizer object, a folder with tokenizer files, or None (the offline
        default); its special-token ids must be ``config.tokens``."""
        self.config = config
        self.tokenizer = resolve_text_tokenizer(tokenizer, config.tokens)
        self._text_ids: dict[str, tuple[int, ...]] = {}
        seq, vis = config.sequence, config.vision
        self.image_processor = Qwen2VLImageProcessor(
            min_pixels=seq.min_pixels,
            max_pixels=seq.max_pixels,
            patch_size=vis.patch_size,
            temporal_patch_size=vis.temporal_patch_size,
            merge_size=vis.spatial_merge_size,
        )

    @classmethod
    def for_model(cls, model) -> SequenceBuilder:
        """The builder a model was trained with: the tokenizer its folder carried (a release's), else the default."""
        return cls(model.config, model_text_tokenizer(model))

    # ------------------------------------------------------------------ pieces
    def _text(self, text: str, cache: bool = True) -> list[int]:
        # The prompt's fixed pieces (headers, camera labels, instructions) repeat in every sample, and
        # a tokenizer call costs ~0.3 ms; proprioception strings do not repeat, so they skip the cache.
        ids = self._text_ids.get(text) if cache else None
        if ids is None:
            ids = tuple(self.tokenizer(text, add_special_tokens=False)["input_ids"])
            if cache and len(self._text_ids) < TEXT_CACHE_SIZE:
                self._text_ids[text] = ids
        return list(ids)

    def _images(self, out: _Tokens, images: Mapping[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        tok, merge = self.config.tokens, self.config.vision.spatial_merge_size
        if not images:
            return torch.zeros(0, self.config.vision.patch_dim), torch.zeros(0, 3, dtype=torch.long)
        side = self.config.sequence.image_longest_side
        resized = [resize_longest_side(np.asarray(image), side) for image in images.values()]
        processed = self.image_processor(images=resized, return_tensors="pt")  # one call: its overhead is per call
        grids = processed["image_grid_thw"].long()  # (I, 3)
        for i, (camera, grid) in enumerate(zip(images, grids, strict=True)):
            out.add(self._text(f"{' ' if i else ''}{camera}: ") + [tok.vision_start])
            out.add_image(tok.image_pad, int(grid[1]) // merge, int(grid[2]) // merge)
            out.add([tok.vision_end])
        return processed["pixel_values"], grids

    def _proprio(self, state: np.ndarray | None, train: bool, rng: np.random.Generator) -> str:
        seq = self.config.sequence
        if state is None or (train and rng.random() < seq.proprio_dropout):
            return ""
        state = np.asarray(state, dtype=np.float64)
        if train and seq.proprio_noise_std > 0:
            state = state + rng.normal(0.0, seq.proprio_noise_std, size=state.shape)
        return discretise_state(state, seq.proprio_bins)

    def _header(self, out: _Tokens, embodiment: str | None) -> None:
        tok = self.config.tokens
        out.add([tok.im_start] + self._text(f"system\n{embodiment or self.config.sequence.embodiment_prompt}"))
        out.add([tok.im_end] + self._text("\n") + [tok.im_start] + self._text("user\nObservation: "))

    def _assistant(self, out: _Tokens) -> None:
        tok = self.config.tokens
        out.add([tok.im_end] + self._text("\n") + [tok.im_start] + self._text("assistant\n"))

    # ------------------------------------------------------------------ samples
    def action_sample(
        self,
        images: Mapping[str, np.ndarray],
        instruction: str | Sequence[str],  # several = goal / step-level / paraphrases: one drawn per sample
        state: np.ndarray | None = None,
        actions: np.ndarray | None = None,  # (h <= H, A) normalised
        dof_mask: np.ndarray | None = None,  # (A,) bool; default all DoFs
        action_codes: np.ndarray | None = None,  # (num_tokens,) discrete codes, pad -1
        train: bool = False,
        rng: np.random.Generator | None = None,
        embodiment: str | None = None,
    ) -> Sample:
        """A robot sample; at inference leave ``actions``/``action_codes`` out."""
        rng = rng or np.random.default_rng()
        if not isinstance(instruction, str):
            if not instruction:
                raise PolicyError("instruction list is empty")
            instruction = instruction[int(rng.integers(len(instruction)))] if train else instruction[0]
        out = _Tokens()
        self._header(out, embodiment)
        pixels, grids = self._images(out, images)
        out.add(self._text(f" Instruction: {instruction} Proprioception: "))
        proprio = self._proprio(state, train, rng)
        if proprio:
            out.add(self._text(proprio, cache=False), TokenType.PROPRIO)
        self._assistant(out)
        flow_position = out.next_pos  # the flow block continues here, skipping discrete tokens
        if action_codes is not None:
            out.add(self._action_ids(action_codes), TokenType.ACTION_AR, supervise=True)
        acts, act_mask, dofs = self._action_targets(actions, dof_mask)
        return self._finish(out, flow_position, pixels, grids, acts, act_mask, dofs)

    def multimodal_sample(
        self, images: Mapping[str, np.ndarray], question: str, answer: str | None = None, embodiment: str | None = None
    ) -> Sample:
        """VQA / grounding: text answer (with ``<box>``/``<point>`` markup) supervised by CE; no actions."""
        out = _Tokens()
        self._header(out, embodiment)
        pixels, grids = self._images(out, images)
        out.add(self._text(f" {question}"))
        self._assistant(out)
        flow_position = out.next_pos
        if answer is not None:
            out.add(self._text(answer) + [self.config.tokens.im_end], supervise=True)
        acts, act_mask, dofs = self._action_targets(None, None)
        return self._finish(out, flow_position, pixels, grids, acts, act_mask, dofs)

    def _action_ids(self, codes: np.ndarray) -> list[int]:
        codes = np.asarray(codes).reshape(-1)
        codes = codes[codes >= 0]  # -1 pads
        if codes.size and codes.max() >= self.config.action_vocab_size:
            raise PolicyError(f"action code {int(codes.max())} >= action_vocab_size {self.config.action_vocab_size}")
        return [self.config.action_token_offset + int(c) for c in codes]

    def _action_targets(self, actions, dof_mask):
        horizon, dim = self.config.action.horizon, self.config.action.action_dim
        padded = np.zeros((horizon, dim), dtype=np.float32)
        valid = np.zeros(horizon, dtype=bool)
        if actions is not None:
            actions = np.asarray(actions, dtype=np.float32)
            if actions.ndim != 2 or actions.shape[1] != dim or not 1 <= actions.shape[0] <= horizon:
                raise PolicyError(f"actions must be (1..{horizon}, {dim}), got {actions.shape}")
            padded[: actions.shape[0]] = actions
            valid[: actions.shape[0]] = True
        dofs = np.ones(dim, dtype=bool) if dof_mask is None else np.asarray(dof_mask, dtype=bool)
        if dofs.shape != (dim,):
            raise PolicyError(f"dof_mask must have shape ({dim},), got {dofs.shape}")
        return padded, valid, dofs

    def _finish(self, out, flow_position, pixels, grids, acts, act_mask, dofs) -> Sample:
        return Sample(
            input_ids=np.asarray(out.ids, dtype=np.int64),
            token_types=np.asarray(out.types, dtype=np.int64),
            position_ids=out.positions().astype(np.int64),
            labels=np.asarray(out.labels, dtype=np.int64),
            flow_position=int(flow_position),
            pixel_values=pixels.float(),
            image_grid_thw=grids,
            actions=acts,
            action_mask=act_mask,
            dof_mask=dofs,
        )

    # ------------------------------------------------------------------ batching
    def collate(self, samples: Sequence[Sample]) -> Batch:
        """Right-pad to the longest sample and stack."""
        if not samples:
            raise PolicyError("cannot collate an empty list of samples")
        length = max(len(s.input_ids) for s in samples)
        b = len(samples)
        ids = np.full((b, length), self.config.tokens.pad, dtype=np.int64)
        types = np.zeros((b, length), dtype=np.int64)
        mask = np.zeros((b, length), dtype=bool)
        labels = np.full((b, length), IGNORE_INDEX, dtype=np.int64)
        pos = np.zeros((3, b, length), dtype=np.int64)
        for i, s in enumerate(samples):
            n = len(s.input_ids)
            ids[i, :n], types[i, :n], mask[i, :n], labels[i, :n] = s.input_ids, s.token_types, True, s.labels
            pos[:, i, :n] = s.position_ids
        return Batch(
            input_ids=torch.from_numpy(ids),
            token_types=torch.from_numpy(types),
            attention_mask=torch.from_numpy(mask),
            position_ids=torch.from_numpy(pos),
            flow_position=torch.tensor([s.flow_position for s in samples], dtype=torch.long),
            labels=torch.from_numpy(labels),
            pixel_values=torch.cat([s.pixel_values for s in samples]),
            image_grid_thw=torch.cat([s.image_grid_thw for s in samples]),
            actions=torch.from_numpy(np.stack([s.actions for s in samples])),
            action_mask=torch.from_numpy(np.stack([s.action_mask for s in samples])),
            dof_mask=torch.from_numpy(np.stack([s.dof_mask for s in samples])),
        )

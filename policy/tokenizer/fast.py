"""FAST action tokenizer (Pertsch et al. 2025), the baseline the report replaces (§2.1.2, §5.3).

A chunk (H, 26) is DCT-transformed over time per dimension, scaled and rounded to integers, and
flattened frequency-major (all dimensions' DC terms, then the first harmonic, ...). Each integer
becomes one unicode character and a byte-pair encoding trained with HuggingFace ``tokenizers`` on
our data compresses the string: smooth chunks have long runs of zero high-frequency coefficients,
which BPE merges into few tokens. Because the order is frequency-major, truncating a too-long
sequence only drops the highest frequencies, and decoding any token sequence (malformed, padded,
truncated) yields a valid chunk: unknown ids are skipped and the coefficient string is padded with
zeros or cut to ``H * 26``. Masked DoFs are zeroed before the transform.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from tokenizers import Tokenizer, models, trainers

from policy.errors import PolicyError
from policy.tokenizer.base import ACTION_DIM, PAD, check_chunk, check_codes, read_meta, write_meta
from policy.tokenizer.dct import dct, idct

BPE_FILE = "bpe.json"
SYMBOL_BASE = 0xE000  # Unicode private-use area: no normaliser or pre-tokenizer treats these specially
MAX_SYMBOLS = 6400  # size of that area


def coefficients(actions: np.ndarray, dof_mask: np.ndarray, scale: float) -> np.ndarray:
    """(N, H, 26) chunks -> (N, H*26) rounded, scaled DCT coefficients, frequency-major."""
    masked = actions * dof_mask[:, None, :]
    coeffs = np.rint(dct(masked, axis=1) * scale).astype(np.int64)  # (N, H, 26) frequency k in axis 1
    return coeffs.reshape(coeffs.shape[0], -1)


class FASTTokenizer:
    kind: ClassVar[str] = "fast"

    def __init__(self, bpe: Tokenizer, horizon: int, scale: float, max_abs: int, num_tokens: int) -> None:
        self.bpe, self.horizon, self.scale, self.max_abs, self.num_tokens = bpe, horizon, scale, max_abs, num_tokens
        self.vocab_size = bpe.get_vocab_size()

    # ----------------------------------------------------------------- fitting
    @classmethod
    def fit(
        cls,
        actions: Any,
        dof_mask: Any,
        vocab_size: int = 1024,
        scale: float = 10.0,
        max_tokens: int | None = None,
        min_frequency: int = 2,
    ) -> FASTTokenizer:
        """Train the BPE on (N, H, 26) normalised chunks.

        ``max_tokens`` (the encoded row width) defaults to the longest training chunk plus 25%.
        Coefficients beyond the training range are clipped at encode time.
        """
        acts, mask = check_chunk(actions, dof_mask)
        if scale <= 0:
            raise PolicyError(f"scale must be > 0, got {scale}")
        coeffs = coefficients(acts.double().numpy(), mask.numpy(), scale)  # (N, H*26)
        max_abs = int(np.abs(coeffs).max()) if coeffs.size else 0
        n_symbols = 2 * max_abs + 1
        if n_symbols > MAX_SYMBOLS:
            raise PolicyError(
                f"scale={scale} yields coefficients up to ±{max_abs}, beyond the {MAX_SYMBOLS} "
                "symbols FAST can map; lower the scale or normalise the actions"
            )
        if vocab_size < n_symbols:
            raise PolicyError(
                f"vocab_size={vocab_size} is smaller than the {n_symbols} base symbols "
                f"(coefficients ±{max_abs} at scale={scale}); raise vocab_size or lower scale"
            )
        alphabet = [chr(SYMBOL_BASE + i) for i in range(n_symbols)]
        bpe = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(
            vocab_size=vocab_size, min_frequency=min_frequency, initial_alphabet=alphabet, show_progress=False
        )
        strings = [_to_string(row, max_abs) for row in coeffs]
        bpe.train_from_iterator(strings, trainer=trainer)
        longest = max((len(e.ids) for e in bpe.encode_batch(strings)), default=1)
        width = max_tokens if max_tokens is not None else math.ceil(1.25 * longest)
        if width < 1:
            raise PolicyError(f"max_tokens must be >= 1, got {max_tokens}")
        return cls(bpe, acts.shape[1], float(scale), max_abs, int(width))

    # ----------------------------------------------------------------- protocol
    def encode(self, actions: Any, dof_mask: Any, state: torch.Tensor | None = None) -> torch.Tensor:
        """(B, H, 26) -> (B, num_tokens) BPE ids, PAD-filled; longer sequences lose their highest frequencies."""
        acts, mask = check_chunk(actions, dof_mask)
        if acts.shape[1] != self.horizon:
            raise PolicyError(f"this FAST tokenizer was fitted on H={self.horizon} frames, got H={acts.shape[1]}")
        coeffs = np.clip(
            coefficients(acts.double().cpu().numpy(), mask.cpu().numpy(), self.scale), -self.max_abs, self.max_abs
        )
        out = np.full((coeffs.shape[0], self.num_tokens), PAD, dtype=np.int64)
        for i, enc in enumerate(self.bpe.encode_batch([_to_string(row, self.max_abs) for row in coeffs])):
            ids = enc.ids[: self.num_tokens]
            out[i, : len(ids)] = ids
        return torch.from_numpy(out).to(acts.device)

    def decode(
        self,
        codes: Any,
        state: torch.Tensor | None = None,
        horizon: int | None = None,
        dof_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, T) ids -> (B, H, 26); never fails on malformed ids (they are skipped)."""
        codes = check_codes(codes, self.num_tokens)
        if horizon is not None and horizon != self.horizon:
            raise PolicyError(f"FAST decodes only its fitted horizon H={self.horizon}, got horizon={horizon}")
        n = self.horizon * ACTION_DIM
        coeffs = np.zeros((codes.shape[0], n), dtype=np.float64)
        for i, row in enumerate(codes.cpu().numpy()):
            values = self._symbols(row)[:n]
            coeffs[i, : len(values)] = values
        actions = idct(coeffs.reshape(-1, self.horizon, ACTION_DIM) / self.scale, axis=1)
        out = torch.from_numpy(actions).to(torch.float32)
        if dof_mask is not None:
            out = out * torch.as_tensor(dof_mask)[:, None, :].cpu().to(out.dtype)
        return out.to(codes.device)

    def _symbols(self, ids: np.ndarray) -> list[int]:
        text = "".join(tok for i in ids if 0 <= i < self.vocab_size and (tok := self.bpe.id_to_token(int(i))))
        n_symbols = 2 * self.max_abs + 1
        return [ord(c) - SYMBOL_BASE - self.max_abs for c in text if 0 <= ord(c) - SYMBOL_BASE < n_symbols]

    def tokens_per_chunk(self, actions: Any, dof_mask: Any) -> np.ndarray:
        """(N,) number of non-pad tokens per chunk (compression diagnostics)."""
        return (self.encode(actions, dof_mask) != PAD).sum(1).cpu().numpy()

    # ----------------------------------------------------------------- persistence
    def save(self, directory: str | os.PathLike[str]) -> Path:
        out = write_meta(
            directory,
            {
                "kind": self.kind,
                "format": 1,
                "horizon": self.horizon,
                "scale": self.scale,
                "max_abs": self.max_abs,
                "num_tokens": self.num_tokens,
            },
        )
        (out / BPE_FILE).write_text(self.bpe.to_str())
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> FASTTokenizer:
        meta = read_meta(directory, cls.kind)
        path = Path(directory) / BPE_FILE
        if not path.is_file():
            raise PolicyError(f"missing {BPE_FILE} in {str(directory)!r}")
        try:
            bpe = Tokenizer.from_str(path.read_text())
        except Exception as err:  # tokenizers raises a plain Exception on a corrupt file
            raise PolicyError(f"{path} is not a valid tokenizers BPE file: {err}") from err
        missing = [k for k in ("horizon", "scale", "max_abs", "num_tokens") if k not in meta]
        if missing:
            raise PolicyError(f"{Path(directory) / 'tokenizer.json'} lacks field(s) {missing}")
        return cls(bpe, int(meta["horizon"]), float(meta["scale"]), int(meta["max_abs"]), int(meta["num_tokens"]))


def _to_string(row: np.ndarray, max_abs: int) -> str:
    return "".join(chr(SYMBOL_BASE + int(v) + max_abs) for v in row)

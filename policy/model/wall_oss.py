"""Wall-OSS-0.5: Qwen2.5-VL (VL expert) + Action expert, trained by flow matching and two CE losses."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from policy.batch import IGNORE_INDEX, Batch
from policy.config import WallOSSConfig
from policy.errors import PolicyError
from policy.model import flow, release, weights_io
from policy.model.action_head import ActionHead
from policy.model.decoder import MoTDecoder, StreamInput
from policy.model.denoise import flow_layout, initial_noise, sample_cached
from policy.model.hf_loading import config_from_qwen2_5_vl, load_qwen2_5_vl_weights
from policy.model.mask import vl_mask
from policy.model.mot import KV
from policy.model.rope import text_positions
from policy.model.vision import build_vision_tower


def _init_weights(module: nn.Module) -> None:
    """Qwen2.5-VL's scheme (normal, std 0.02; zero biases); norms keep their unit gain."""
    if isinstance(module, (nn.Linear, nn.Conv3d, nn.Embedding)):
        nn.init.normal_(module.weight, std=0.02)
        if getattr(module, "bias", None) is not None:
            nn.init.zeros_(module.bias)


def _ce(h: torch.Tensor, weight: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean CE of ``h @ weight.T`` against ``target``; an empty selection gives a graph-connected 0."""
    if target.numel() == 0:
        return h.sum() * 0.0 + weight[:0].sum()
    return F.cross_entropy((h @ weight.T).float(), target)


class _Backbone(nn.Module):
    """Holds the vision tower and decoder under Qwen2.5-VL's ``model.visual`` / ``model.language_model``."""

    def __init__(self, config: WallOSSConfig) -> None:
        super().__init__()
        self.visual = build_vision_tower(config.vision)
        self.language_model = MoTDecoder(config)


class WallOSS(nn.Module):
    def __init__(self, config: WallOSSConfig) -> None:
        super().__init__()
        self.config = config
        self.model = _Backbone(config)
        self.lm_head = nn.Linear(config.text.hidden_size, config.total_vocab_size, bias=False)
        if config.text.tie_word_embeddings:
            self.lm_head.weight = self.model.language_model.embed_tokens.weight
        self.action_head = ActionHead(config.action)
        self.apply(_init_weights)

    # ----------------------------------------------------------------- streams
    @property
    def decoder(self) -> MoTDecoder:
        return self.model.language_model

    def embed_prefix(self, batch: Batch) -> torch.Tensor:
        """Token embeddings with each ``<|image_pad|>`` replaced by its vision-tower token: (B, L, D)."""
        x = self.decoder.embed_tokens(batch.input_ids)
        is_image = batch.input_ids == self.config.tokens.image_pad
        if batch.pixel_values.numel() == 0:
            return x
        visual = self.model.visual
        pixels = batch.pixel_values.to(next(visual.parameters()).dtype)
        image_tokens = visual(pixels, grid_thw=batch.image_grid_thw).to(x.dtype)  # (N_img_tokens, D)
        if image_tokens.shape[0] != int(is_image.sum()):
            raise PolicyError(
                f"batch has {int(is_image.sum())} image-pad tokens but its images give {image_tokens.shape[0]} tokens"
            )
        return x.masked_scatter(is_image[..., None], image_tokens)

    def _vl_stream(self, batch: Batch) -> StreamInput:
        return StreamInput(self.embed_prefix(batch), batch.position_ids, vl_mask(batch.attention_mask))

    def _flow_stream(self, batch: Batch, noisy: torch.Tensor, tau: torch.Tensor) -> StreamInput:
        tokens = self.action_head.embed(noisy, batch.dof_mask, tau)  # (B, H, Da)
        return StreamInput(tokens, *flow_layout(batch, noisy.shape[1]))

    def forward(
        self, batch: Batch, noisy: torch.Tensor, tau: torch.Tensor, stop_gradient: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Uncached joint pass -> VL hidden (B, L, D), velocity (B, H, A)."""
        vl = self._vl_stream(batch)
        h_vl, h_act, _ = self.decoder(vl=vl, act=self._flow_stream(batch, noisy, tau), stop_gradient=stop_gradient)
        return h_vl, self.action_head.velocity(h_act)

    def encode_prefix(self, batch: Batch) -> tuple[torch.Tensor, list[KV]]:
        """VL stream only -> final hidden (B, L, D) and the per-layer key/value cache."""
        h_vl, _, cache = self.decoder(vl=self._vl_stream(batch))
        return h_vl, cache

    # ----------------------------------------------------------------- training
    def compute_loss(
        self, batch: Batch, noise: torch.Tensor | None = None, tau: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """-> {"loss", "flow", "act_ce", "mm_ce"}; ``noise``/``tau`` may be given for reproducibility."""
        cfg = self.config
        actions = batch.actions.float()
        noise = torch.randn_like(actions) if noise is None else noise
        tau = flow.sample_tau(actions.shape[0], cfg.flow, actions.device) if tau is None else tau
        a_tau = flow.noisy_actions(actions, noise, tau)
        h_vl, velocity = self(batch, a_tau.to(self.action_head.dtype), tau, cfg.loss.stop_gradient)
        mask = (batch.action_mask[:, :, None] & batch.dof_mask[:, None, :]).float()  # (B, H, A)
        flow_loss = flow.flow_loss(cfg.flow, velocity, a_tau, actions, noise, tau, mask)
        act_ce, mm_ce = self._ce_losses(h_vl, batch.labels)
        total = cfg.loss.flow_weight * flow_loss + cfg.loss.mm_ce_weight * mm_ce
        if cfg.loss.flow_only:
            act_ce = act_ce.detach()  # still reported, but no gradient (flow-only ablation)
        else:
            total = total + cfg.loss.act_ce_weight * act_ce
        return {"loss": total, "flow": flow_loss, "act_ce": act_ce, "mm_ce": mm_ce}

    def _ce_losses(self, h_vl: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-token CE on supervised positions only, split into discrete-action and text targets.

        Each softmax runs over its own part of the vocabulary: an action code competes with the other
        codes, a text token with text. Besides keeping codes out of text (and text out of action
        chunks), it keeps the LM head off the 150k text rows for action targets, which are 90% of
        the supervised tokens and would otherwise dominate a small model's step.
        """
        targets = labels[:, 1:]
        keep = targets != IGNORE_INDEX
        h = h_vl[:, :-1][keep]  # (K, D): the LM head runs only where there is a target
        target = targets[keep]
        offset = self.config.action_token_offset
        is_action = target >= offset
        weight = self.lm_head.weight  # (V_text + V_act, D)
        return (
            _ce(h[is_action], weight[offset:], target[is_action] - offset),
            _ce(h[~is_action], weight[:offset], target[~is_action]),
        )

    # ----------------------------------------------------------------- inference
    @torch.no_grad()
    def sample_actions(
        self, batch: Batch, num_steps: int | None = None, noise: torch.Tensor | None = None, use_cache: bool = True
    ) -> torch.Tensor:
        """Euler-integrate the flow from noise (t = 0) to t = s -> normalised actions (B, H, A); masked DoFs are 0.

        With ``use_cache`` the prefix is encoded once and its keys/values serve every step
        (:func:`policy.model.denoise.sample_cached`, the path the CUDA graph replays).
        """
        cfg = self.config
        steps = cfg.flow.num_steps if num_steps is None else num_steps
        if use_cache:
            return sample_cached(self, batch, steps, noise)
        dtype = self.action_head.dtype

        def velocity_fn(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            return self(batch, x.to(dtype), tau)[1]

        actions = flow.euler_sample(velocity_fn, initial_noise(cfg, batch, noise), steps, end=cfg.flow.time_scale)
        return actions * batch.dof_mask[:, None, :]

    @torch.no_grad()
    def generate_text(self, batch: Batch, max_new_tokens: int) -> torch.Tensor:
        """Greedy KV-cached decoding after each row's prompt -> (B, max_new_tokens) ids.

        Tokens after the first ``<|im_end|>``/``<|endoftext|>`` are set to the pad id. Only text ids
        are eligible (discrete action codes are excluded).
        """
        if max_new_tokens < 1:
            raise PolicyError(f"max_new_tokens must be >= 1, got {max_new_tokens}")
        vocab, tokens_cfg = self.config.text.vocab_size, self.config.tokens
        h_vl, cache = self.encode_prefix(batch)
        valid = batch.attention_mask
        last = valid.long().sum(1) - 1  # (B,) right padding: last real token
        rows = torch.arange(batch.batch_size, device=valid.device)
        next_pos = (batch.position_ids.amax(0).masked_fill(~valid, -1)).amax(1) + 1  # (B,)
        token = self.lm_head(h_vl[rows, last])[:, :vocab].argmax(-1)  # (B,)
        out = [token]
        for step in range(max_new_tokens - 1):
            valid = torch.cat([valid, valid.new_ones(valid.shape[0], 1)], dim=1)
            x = self.decoder.embed_tokens(token)[:, None]
            h, _, cache = self.decoder(
                vl=StreamInput(x, text_positions(next_pos + step, 1), valid[:, None, None, :]), past=cache
            )
            token = self.lm_head(h[:, -1])[:, :vocab].argmax(-1)
            out.append(token)
        ids = torch.stack(out, dim=1)  # (B, T)
        is_end = (ids == tokens_cfg.im_end) | (ids == tokens_cfg.pad)
        after_end = (is_end.long().cumsum(1) - is_end.long()) > 0
        return ids.masked_fill(after_end, tokens_cfg.pad)

    # ----------------------------------------------------------------- persistence
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write a WallOSS model folder (``config.json`` + ``model.safetensors``, :mod:`policy.model.weights_io`)."""
        return weights_io.save_weights(self, directory)

    @classmethod
    def build(
        cls, config: WallOSSConfig, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
    ) -> WallOSS:
        """Construct directly on ``device`` in ``dtype`` (no fp32 CPU copy of a 4B+ model first)."""
        previous = torch.get_default_dtype()
        torch.set_default_dtype(dtype)
        try:
            with torch.device(device):
                return cls(config)
        finally:
            torch.set_default_dtype(previous)

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
    ) -> WallOSS:
        """A WallOSS checkpoint folder, or a folder in one of the released Wall-OSS-0.5 layouts."""
        if release.is_release_dir(directory):
            return cls.from_wall_oss(directory, device=device, dtype=dtype)
        model = cls.build(weights_io.read_config(directory), device, dtype)
        return weights_io.load_weights(model, directory, device)

    @classmethod
    def from_wall_oss(
        cls,
        path: str | Path,
        config: WallOSSConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype | None = None,
    ) -> WallOSS:
        """Load a released Wall-OSS-0.5 folder (original snapshot or LeRobot ``wall_oss_05`` layout) by value.

        Dims come from its config.json and weights; ``config`` supplies the rest (e.g. the run's
        action-code vocabulary, appended to the embedding). Report: ``model.load_report``.
        """
        config = release.config_from_release(path, config)
        with torch.device("meta"):  # built without memory; the release's tensors are then assigned by value
            model = cls(config)
        return release.load_release(model, path, device, dtype)

    def save_wall_oss(self, directory: str | Path, stats=None, layout: str = "native") -> Path:
        """Write the released layout (LeRobot's ``wall_oss_05`` folder by default), with q01/q99 stats if given."""
        return release.save_release(self, directory, stats, layout)

    @classmethod
    def from_qwen2_5_vl(
        cls,
        path: str | Path,
        config: WallOSSConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> WallOSS:
        """Build from a local Qwen2.5-VL directory; the load report is at ``model.load_report``.

        VL-expert dims come from the checkpoint's config.json; the Action expert (and the flow,
        loss and sequence settings) from ``config``, or width = MLP = the VL width when omitted.
        """
        model = cls.build(config_from_qwen2_5_vl(path, config), device, dtype)
        model.load_report = load_qwen2_5_vl_weights(model, path)
        return model

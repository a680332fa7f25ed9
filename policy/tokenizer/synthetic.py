"""Synthetic smooth action chunks for tests and benchmarks (no robot data needed).

Trajectories are random sums of low-frequency sinusoids living on a low-dimensional "task"
manifold (so they are compressible, like real motions), offset by a linear function of the state
(observation-conditioned), with half the chunks using the stationary-ALOHA DoF mask (base, lift
and head zeroed). Visual features are a noisy nonlinear function of the task latent and the state,
so an alignment objective has something real to find; ``next_obs`` is the state moved by the
chunk's last action, the consequence a next-frame predictor should learn.
"""

from __future__ import annotations

import numpy as np

from policy.tokenizer.base import ACTION_DIM

MOBILE_ONLY = slice(20, 26)  # base velocity, lift, head: absent on the stationary ALOHA


def smooth_chunks(
    n: int,
    horizon: int = 30,
    state_dim: int = 8,
    visual_dim: int = 32,
    latent_dim: int = 6,
    num_freqs: int = 3,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Arrays ``actions`` (n, H, 26) float32, ``dof_mask`` (n, 26) bool, ``state`` (n, S),
    ``visual`` (n, V) and ``next_obs`` (n, S)."""
    rng = np.random.default_rng(seed)
    # The generative maps are fixed by the seed's first draws, shared by every chunk of the set.
    mix = rng.normal(size=(latent_dim, ACTION_DIM, num_freqs, 2)) / np.sqrt(latent_dim)
    state_map = rng.normal(size=(state_dim, ACTION_DIM)) * 0.3 / np.sqrt(max(state_dim, 1))
    vis_map = rng.normal(size=(latent_dim + state_dim, visual_dim)) / np.sqrt(latent_dim + state_dim)
    act_to_state = rng.normal(size=(ACTION_DIM, state_dim)) * 0.5 / np.sqrt(ACTION_DIM)

    z = rng.normal(size=(n, latent_dim))  # (n, P) task latent
    state = rng.normal(size=(n, state_dim))  # (n, S)
    t = np.linspace(0.0, 1.0, horizon)  # (H,)
    freqs = 0.5 * np.arange(1, num_freqs + 1)  # cycles per chunk: low frequencies only
    phase = np.pi * freqs[None, :] * t[:, None]  # (H, F)
    basis = np.stack([np.sin(2 * phase), np.cos(2 * phase)], -1) / freqs[None, :, None]  # (H, F, 2) 1/f falloff
    amps = np.einsum("np,pdfc->ndfc", z, mix)  # (n, 26, F, 2)
    actions = 0.3 * np.einsum("ndfc,hfc->nhd", amps, basis) + (state @ state_map)[:, None, :]  # (n, H, 26)

    dof_mask = np.ones((n, ACTION_DIM), dtype=bool)
    dof_mask[rng.random(n) < 0.5, MOBILE_ONLY] = False
    actions = actions * dof_mask[:, None, :]
    visual = np.tanh(np.concatenate([z, state], 1) @ vis_map) + 0.05 * rng.normal(size=(n, visual_dim))
    next_obs = state + actions[:, -1, :] @ act_to_state
    return {
        "actions": actions.astype(np.float32),
        "dof_mask": dof_mask,
        "state": state.astype(np.float32),
        "visual": visual.astype(np.float32),
        "next_obs": next_obs.astype(np.float32),
    }

"""Flow matching: time sampling, Action-Space Supervision vs weighted velocity loss, Euler sampler."""

from __future__ import annotations

import torch

from policy.config import FlowConfig
from policy.model import flow


def test_tau_is_beta_skewed_towards_noise():
    torch.manual_seed(0)
    tau = flow.sample_tau(200_000, FlowConfig(), torch.device("cpu"))
    assert tau.min() >= 0 and tau.max() <= 0.999
    # u ~ Beta(1.5, 1): E[u] = 0.6, so E[tau] = 0.999 * 0.4; P(tau < 0.5) = P(u > 0.4995) = 1 - 0.4995^1.5
    assert abs(float(tau.mean()) - 0.999 * 0.4) < 3e-3
    assert abs(float((tau < 0.5).float().mean()) - (1 - 0.4995**1.5)) < 5e-3


def test_action_space_loss_equals_weighted_velocity_loss():
    g = torch.Generator().manual_seed(1)
    b, h, a = 5, 8, 26
    actions, noise, velocity = (torch.randn(b, h, a, generator=g) for _ in range(3))
    tau = torch.rand(b, generator=g)
    mask = (torch.rand(b, h, a, generator=g) > 0.3).float()
    a_tau = flow.noisy_actions(actions, noise, tau)
    action_space = flow.action_space_loss(velocity, a_tau, actions, tau, mask)  # eq. 8
    weighted = flow.velocity_loss(velocity, actions, noise, mask, weight=(1 - tau) ** 2)  # eq. 9
    torch.testing.assert_close(action_space, weighted)
    plain = flow.velocity_loss(velocity, actions, noise, mask)
    assert not torch.allclose(action_space, plain)


def test_perfect_velocity_gives_zero_loss_and_masked_entries_are_ignored():
    actions, noise = torch.randn(2, 4, 26), torch.randn(2, 4, 26)
    tau = torch.tensor([0.1, 0.7])
    mask = torch.ones(2, 4, 26)
    mask[:, 2:] = 0  # padded horizon
    velocity = actions - noise
    velocity[:, 2:] += 100.0
    a_tau = flow.noisy_actions(actions, noise, tau)
    assert float(flow.action_space_loss(velocity, a_tau, actions, tau, mask)) < 1e-10


def test_euler_sampler_integrates_from_noise_to_data():
    target = torch.randn(3, 4, 26)
    noise = torch.randn(3, 4, 26)
    # The exact conditional velocity towards one target: (A - x) / (1 - tau).
    out = flow.euler_sample(lambda x, tau: (target - x) / (1 - tau[:, None, None]), noise, num_steps=10)
    torch.testing.assert_close(out, target)

"""The POLISH training loss, in closed form for diagonal Gaussians (torch).

policy loss = KL(pi || pi_MCTS) + entropy_coef * H(pi)   (the paper's L(D, pi), Proposition 3;
                                                          entropy_coef = 1 is the paper's)
value loss  = PPO2's clipped value loss on GAE targets along the search trajectory
"""

from __future__ import annotations

import math

import torch

_HALF_LOG_2PI_E = 0.5 * math.log(2 * math.pi * math.e)


def gaussian_kl(mean_p, log_std_p, mean_q, log_std_q) -> torch.Tensor:
    """KL(N(mean_p, e^(2 log_std_p)) || N(mean_q, e^(2 log_std_q))), summed over the action dims.

    Both stds as logs, so that two equal Gaussians give exactly zero gradient (with
    ``log(exp(x))`` the round-off is a gradient that Adam would turn into a drift)."""
    # Written with exp(2 (log_std_p - log_std_q)) rather than var_p / var_q: autograd then gives
    # exactly -1 + exp(0) = 0 for equal stds.
    kl = (log_std_q - log_std_p + 0.5 * torch.exp(2 * (log_std_p - log_std_q))
          + 0.5 * ((mean_p - mean_q) * torch.exp(-log_std_q)) ** 2 - 0.5)
    return kl.sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    return (log_std + _HALF_LOG_2PI_E).sum(-1)


def clipped_value_loss(pred, old, target, clip: float | None) -> torch.Tensor:
    unclipped = (pred - target) ** 2
    if clip is None:
        return 0.5 * unclipped.mean()
    clipped = (old + torch.clamp(pred - old, -clip, clip) - target) ** 2
    return 0.5 * torch.max(unclipped, clipped).mean()

"""Policy-improvement targets: what the search's evidence at one root says the policy should be.

At every root the search holds K actions sampled from the policy, the simulations through each
(visits) and each one's mean return (Q). A target turns them into a diagonal Gaussian the policy
is trained toward. Two choices, each a plain function of those arrays:

Which actions the evidence favours (the weights over the K actions):
- ``visits``: (N + 1) / sum(N + 1), the paper's (the authors' code): the search's visit counts.
- ``q``: softmax((Q - max Q) / (temperature * std Q)): advantage weighting (MPO / AWR style;
  the samples come from the policy, so the weighted samples represent pi * exp(A / eta)). The
  temperature is relative to the spread of the root's Q values, so it means the same in every
  state and at every reward scale.
- ``taken``: all the weight on the action the expert took (its own trajectory).

What the weights say about the Gaussian (the form):
- ``fit``: the weighted mean and std of the K actions (the paper's): the target carries the
  noise of K random draws even where the weights are uniform.
- ``shift``: the policy's mean moved by the weighted minus the plain average of the K actions,
  and its std scaled by the ratio of their spreads. Uniform weights (no evidence) give exactly
  the policy; only what the weights prefer moves it.

Actions are compared as the env receives them (clipped to the action bounds) when ``clip`` is
set: a dimension saturated for all K samples then carries no signal, instead of the noise of
samples the env can't tell apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The floor on a target's std: keeps its log and every KL to it finite.
MIN_STD = 1e-3


def visit_weights(visits: np.ndarray) -> np.ndarray:
    """(N + 1) / sum(N + 1) over the last axis."""
    n = np.asarray(visits, dtype=np.float64) + 1.0
    return n / n.sum(axis=-1, keepdims=True)


def visit_target(actions: np.ndarray, visits: np.ndarray, min_std: float = MIN_STD):
    """The paper's target at one root: the mean and std of its K actions (as sampled) weighted
    by (N + 1) / sum(N + 1), the std floored at ``min_std``."""
    n = visits + 1.0
    weights = n / n.sum()
    mean = weights @ actions
    var = weights @ (actions - mean) ** 2
    return mean, np.maximum(np.sqrt(var), min_std)


def q_weights(q: np.ndarray, temperature: float) -> np.ndarray:
    """softmax((Q - max Q) / (temperature * std Q)) over the last axis; uniform where all Q are
    equal (no evidence)."""
    q = np.asarray(q, dtype=np.float64)
    spread = q.std(axis=-1, keepdims=True)
    scale = np.where(spread > 0, temperature * spread, 1.0)
    z = np.where(spread > 0, (q - q.max(axis=-1, keepdims=True)) / scale, 0.0)
    w = np.exp(z)
    return w / w.sum(axis=-1, keepdims=True)


@dataclass(frozen=True)
class TargetSpec:
    weights: str = "q"
    form: str = "shift"
    temperature: float = 1.0  # for q weights, in units of the root's std of Q
    clip: bool = True  # compare actions as the env receives them
    std: str = "fit"  # the target's std: from the weights ("fit") or the policy's ("policy")
    min_std: float = MIN_STD


def search_target(spec: TargetSpec, actions: np.ndarray, visits: np.ndarray, q: np.ndarray,
                  policy_mean: np.ndarray, policy_std: np.ndarray, low: np.ndarray,
                  high: np.ndarray, taken: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target mean, std (each (n, act_dim)) and the weights (n, K) for n roots.

    ``actions`` (n, K, act_dim) as sampled (unclipped), ``visits`` and ``q`` (n, K),
    ``policy_mean`` (n, act_dim) and ``policy_std`` (act_dim,) at search time, ``taken`` (n,)
    the index of the action the expert took."""
    actions = np.asarray(actions, dtype=np.float64)
    if spec.weights == "visits":
        w = visit_weights(visits)
    elif spec.weights == "taken":
        w = np.zeros(np.shape(visits))
        w[np.arange(len(w)), np.asarray(taken)] = 1.0
    else:
        w = q_weights(q, spec.temperature)
    a = np.clip(actions, low, high) if spec.clip else actions
    wm = np.einsum("nk,nkd->nd", w, a)
    wvar = np.einsum("nk,nkd->nd", w, (a - wm[:, None, :]) ** 2)
    policy_std = np.broadcast_to(np.asarray(policy_std, dtype=np.float64), wm.shape)
    if spec.form == "fit":
        mean, std = wm, np.sqrt(wvar)
    else:
        plain = a.mean(axis=1)
        pvar = a.var(axis=1)
        mean = np.asarray(policy_mean, dtype=np.float64) + (wm - plain)
        # A dimension the env saw as (nearly) one value in every sample says nothing about
        # the spread: keep the policy's std there.
        ratio = np.where(pvar > 1e-12, wvar / np.maximum(pvar, 1e-12), 1.0)
        std = policy_std * np.sqrt(ratio)
    if spec.std == "policy":
        std = policy_std.copy()
    return mean, np.maximum(std, spec.min_std), w

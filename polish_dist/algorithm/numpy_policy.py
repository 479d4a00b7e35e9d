"""The search's inference path: the SB3 actor-critic's forward pass in plain numpy.

One torch forward on one observation costs ~30 us here against ~5-10 us for numpy, and the
search evaluates the networks at every expansion, so the tree never calls torch. Matches the
torch forward to 1e-5 (``tests/test_policy.py``).
"""

from __future__ import annotations

import math

import numpy as np

ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}
_LOG_2PI = math.log(2.0 * math.pi)


def _mlp(layers: list[tuple[np.ndarray, np.ndarray, object]], x: np.ndarray) -> np.ndarray:
    for weight, bias, act in layers:
        x = x @ weight + bias
        if act is not None:
            x = act(x)
    return x


def _layers(state: dict, prefix: str, head: str, activation) -> list:
    """SB3's MlpExtractor: Linear + activation per hidden layer (``prefix.<i>``), then ``head``."""
    idx = sorted({int(k[len(prefix):].split(".")[0]) for k in state
                  if k.startswith(prefix) and k.endswith(".weight")})
    layers = [(np.asarray(state[f"{prefix}{i}.weight"], dtype=np.float64).T.copy(),
               np.asarray(state[f"{prefix}{i}.bias"], dtype=np.float64), activation) for i in idx]
    layers.append((np.asarray(state[f"{head}.weight"], dtype=np.float64).T.copy(),
                   np.asarray(state[f"{head}.bias"], dtype=np.float64), None))
    return layers


def _mlp_rows(layers: list[tuple[np.ndarray, np.ndarray, object]], x: np.ndarray) -> np.ndarray:
    """``_mlp`` with each row computed on its own terms: BLAS rounds a one-row product (gemv)
    differently from a many-row one (gemm), so each row is multiplied as a (1, d) matrix of a
    stack (the same product whatever batch it is in; einsum's loop is too, at 2-4x the time)."""
    x = x[:, None, :]
    for weight, bias, act in layers:
        x = x @ weight + bias
        if act is not None:
            x = act(x)
    return x[:, 0, :]


class NumpyPolicy:
    """Gaussian actor mean/std, value, sampling and log-densities, for one obs or a batch."""

    def __init__(self, pi_layers, vf_layers, log_std, obs_norm=None, reward_scale=1.0):
        self.pi_layers = pi_layers
        self.vf_layers = vf_layers
        self.log_std = np.asarray(log_std, dtype=np.float64)
        self.std = np.exp(self.log_std)
        self.obs_norm = obs_norm
        self.reward_scale = float(reward_scale)
        self.act_dim = len(self.log_std)

    @classmethod
    def from_state_dict(cls, state: dict, activation: str = "tanh", obs_norm=None,
                        reward_scale: float = 1.0) -> "NumpyPolicy":
        """From an SB3 ``ActorCriticPolicy`` state dict (as torch tensors or numpy arrays)."""
        if activation not in ACTIVATIONS:
            raise ValueError(f"unsupported activation {activation!r}")
        state = {k: v.detach().cpu().numpy() if hasattr(v, "detach") else v
                 for k, v in state.items()}
        act = ACTIVATIONS[activation]
        pi = _layers(state, "mlp_extractor.policy_net.", "action_net", act)
        vf = _layers(state, "mlp_extractor.value_net.", "value_net", act)
        return cls(pi, vf, state["log_std"], obs_norm, reward_scale)

    def _input(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        return self.obs_norm(obs) if self.obs_norm is not None else obs

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """The Gaussian's mean (the deterministic action), shape (act_dim,) or (n, act_dim)."""
        return _mlp(self.pi_layers, self._input(obs))

    def mean_rows(self, obs: np.ndarray) -> np.ndarray:
        """``mean`` of a (n, obs_dim) batch, each row's bits independent of the batch (for
        rollouts stepped in lockstep that must equal the same rollouts stepped one by one)."""
        return _mlp_rows(self.pi_layers, self._input(obs))

    def value_rows(self, obs: np.ndarray) -> np.ndarray:
        """``value`` of a (n, obs_dim) batch, row by row as ``mean_rows``."""
        return _mlp_rows(self.vf_layers, self._input(obs))[:, 0]

    def value(self, obs: np.ndarray) -> np.ndarray:
        """V(obs) in the policy's (possibly reward-scaled) units, shape () or (n,)."""
        return _mlp(self.vf_layers, self._input(obs))[..., 0]

    def log_prob(self, actions: np.ndarray, mean: np.ndarray,
                 std: np.ndarray | None = None) -> np.ndarray:
        """log N(a; mean, std^2) of each row of ``actions``, summed over dims (``std``: the
        policy's unless given)."""
        log_std = self.log_std if std is None else np.log(std)
        z = (actions - mean) / (self.std if std is None else std)
        return -0.5 * np.sum(z * z, axis=-1) - np.sum(log_std) - 0.5 * self.act_dim * _LOG_2PI

    def sample(self, mean: np.ndarray, n: int, rng: np.random.Generator,
               antithetic: bool = False, std: np.ndarray | None = None) -> np.ndarray:
        """``n`` draws from N(mean, std^2) (``std``: the policy's unless given); antithetic:
        in pairs mean + e, mean - e."""
        std = self.std if std is None else std
        if not antithetic:
            return mean + std * rng.standard_normal((n, self.act_dim))
        half = rng.standard_normal(((n + 1) // 2, self.act_dim))
        eps = np.concatenate([half, -half])[:n]
        return mean + std * eps

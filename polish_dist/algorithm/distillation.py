"""The distillation ceiling: how much of an expert a student takes in when it has all the data
it wants.

The student is the policy itself, its mean regressed onto the expert's targets (squared error
in the policy's stds, Adam, to convergence on held-out states; the best held-out epoch kept).
Its data: whole episodes of the expert acting (``expert_episode_data``), then DAgger rounds —
the student's own mean-action episodes, each state labelled by the expert
(``label_states``), aggregated. What the student then does over whole episodes bounds what any
amount of POLISH's imitation of this expert can give.

Labels may carry a weight per state (``Labelled.weights``, from ``loss_weights``): each state's
squared error then counts in proportion to what an error there costs, and the held-out error
that picks the epoch is weighted the same way.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.learnability import Expert
from polish_dist.algorithm.policy import Policy


@dataclass
class Labelled:
    """States and what the expert says there."""

    obs: np.ndarray  # (n, obs_dim) raw observations
    # (n, act_dim) the expert's target means as the learner gets them (the policy's mean moved
    # by the search's offset; not clipped, or a mean beyond a bound would be pulled in to it)
    targets: np.ndarray
    episode_return: float = float("nan")  # of the episode that visited them, when one did
    env_steps: int = 0
    length: int = 0  # that episode's steps, and whether the env terminated it (not T)
    terminated: bool = False
    # (n,) each state's weight in the student's loss (``loss_weights``); None: all equal
    weights: np.ndarray | None = None
    source: str = ""  # the file it was read from, where it was (a cache's key)

    def __len__(self) -> int:
        return len(self.obs)

    @staticmethod
    def join(parts: list["Labelled"]) -> "Labelled":
        weighted = [p.weights is not None for p in parts]
        if any(weighted) and not all(weighted):
            raise ValueError("joining weighted and unweighted labels")
        return Labelled(np.concatenate([p.obs for p in parts]),
                        np.concatenate([p.targets for p in parts]),
                        env_steps=sum(p.env_steps for p in parts),
                        weights=np.concatenate([p.weights for p in parts]) if all(weighted)
                        else None)


def loss_weights(spreads: np.ndarray, scale: float, clip: float) -> np.ndarray:
    """Each state's weight in the student's loss from its action spread
    (``learnability.action_spread``): the spread over ``scale`` (the training states' mean, so
    the weights average about 1 there and held-out errors are on the same scale), capped at
    ``clip`` so that a few states where one action is worth much don't make the whole fit."""
    if not scale > 0:
        raise ValueError(f"spread scale {scale!r}: must be > 0")
    return np.minimum(np.asarray(spreads, dtype=np.float64) / scale, clip)


def expert_episode_data(env: SnapshotModel, expert: Expert, seed: int,
                        expert_seed: Callable[[int], int]) -> Labelled:
    """The expert acting (its taken action) for a whole episode from ``reset(seed)``, one call
    per step (seed ``expert_seed(n)`` at step n); each state labelled with its target."""
    obs = env.reset(seed=seed)
    rows, targets, total, steps, n = [], [], 0.0, 0, 0
    while True:
        state = env.snapshot()
        c = expert(env, state, expert_seed(n))
        rows.append(obs)
        targets.append(c.target)
        env.restore(state)
        r = env.step(c.taken)
        steps += c.env_steps + 1
        total += r.reward
        n += 1
        obs = r.obs
        if r.terminated or r.truncated:
            break
    return Labelled(np.asarray(rows), np.asarray(targets), total, steps)


def student_episode(env: SnapshotModel, student, seed: int, expert: Expert | None = None,
                    expert_seed: Callable[[int], int] | None = None) -> Labelled:
    """The student's mean action for a whole episode from ``reset(seed)`` (``student``: a
    ``NumpyPolicy``); with an ``expert``, each state it visits labelled (DAgger)."""
    obs = env.reset(seed=seed)
    rows, targets, total, steps, n = [], [], 0.0, 0, 0
    while True:
        if expert is not None:
            state = env.snapshot()
            c = expert(env, state, expert_seed(n))
            rows.append(obs)
            targets.append(c.target)
            steps += c.env_steps
            env.restore(state)
        r = env.step(student.mean(obs))
        steps += 1
        total += r.reward
        n += 1
        obs = r.obs
        if r.terminated or r.truncated:
            break
    act_dim = env.act_dim
    return Labelled(np.asarray(rows).reshape(-1, env.obs_dim),
                    np.asarray(targets).reshape(-1, act_dim), total, steps, n,
                    bool(r.terminated))


@dataclass
class Fit:
    student: Policy
    train_error: float  # RMS of (student mean - target) / std on the training states
    held_out_error: float  # the same on the held-out states, at the kept epoch
    start_held_out_error: float  # the policy's own, before training
    epoch: int  # the kept epoch (0: the policy as it was)
    # (train, held-out) error after each epoch, from epoch 0: a training error that falls while
    # the held-out one rises is the student fitting what is not a function of the state
    curve: list[tuple[float, float]] = field(default_factory=list)
    learning_rate: float = float("nan")
    # the held-out error with every state counted alike (= held_out_error for unweighted
    # labels): what compares with an unweighted student's
    plain_held_out_error: float = float("nan")

    @property
    def lowest_train_error(self) -> float:
        return min(train for train, _ in self.curve)


def copy_policy(policy: Policy, weights: dict | None = None) -> Policy:
    """An independent copy of ``policy`` (its network, normaliser and reward scale), with
    ``weights`` loaded when given."""
    out = Policy(copy.deepcopy(policy.torch), policy.env_id, policy.obs_norm,
                 policy.reward_scale)
    if weights is not None:
        out.set_weights(weights)
    return out


def widen(policy: Policy, width: int) -> Policy:
    """A copy of ``policy`` whose actor's hidden layers have ``width`` units and that computes the
    same mean: each added unit has its own fresh incoming weights and zero outgoing ones, and
    the kept units read nothing from the added ones, so the function is unchanged until
    training moves them. A student with room for a correction its 64-unit network can't hold;
    the critic and the log-std are kept as they are."""
    from polish_dist.errors import PolicyError

    p = policy.torch
    arch = p.net_arch if isinstance(p.net_arch, dict) else {"pi": p.net_arch, "vf": p.net_arch}
    if not arch["pi"] or width < max(arch["pi"]):
        raise PolicyError(f"a student width of {width}: the policy's actor has hidden layers "
                          f"{arch['pi']}; it can only be widened")
    kwargs = p._get_constructor_parameters()
    kwargs["net_arch"] = {"pi": [width] * len(arch["pi"]), "vf": list(arch["vf"])}
    if hasattr(p, "share_features_extractor"):
        kwargs["share_features_extractor"] = p.share_features_extractor
    wide = type(p)(**kwargs)
    old, new = p.state_dict(), wide.state_dict()
    for key, value in old.items():
        if key.startswith(("mlp_extractor.policy_net.", "action_net.")):
            target = new[key].clone()
            if value.ndim == 2:
                rows, cols = value.shape
                target[:rows, :cols] = value
                target[:rows, cols:] = 0.0  # the kept units (and the mean) don't read the added
            else:
                target[:len(value)] = value
            new[key] = target
        else:
            new[key] = value.clone()
    wide.load_state_dict(new)
    return Policy(wide, policy.env_id, policy.obs_norm, policy.reward_scale)


def _mean(policy: Policy, obs: torch.Tensor) -> torch.Tensor:
    p = policy.torch
    features = p.extract_features(obs)
    pi = features if p.share_features_extractor else features[0]
    return p.action_net(p.mlp_extractor.forward_actor(pi))


def fit_student(policy: Policy, train: Labelled, held_out: Labelled, epochs: int = 100,
                learning_rate: float = 1e-3, batch_size: int = 256, seed: int = 0,
                width: int | None = None) -> Fit:
    """A copy of ``policy`` (its actor widened to ``width`` units when given) with its mean
    regressed onto ``train``'s targets; the epoch with the lowest held-out error is kept (the
    policy itself when none beats it)."""
    if width:
        with torch.random.fork_rng():  # (the added units' initial weights, seeded here only)
            torch.manual_seed(seed)
            student = widen(policy, width)
    else:
        student = copy_policy(policy)
    std = torch.as_tensor(policy.numpy().std, dtype=torch.float32)

    def tensors(data: Labelled):
        obs = student.obs_norm(data.obs) if student.obs_norm is not None else data.obs
        return (torch.as_tensor(obs, dtype=torch.float32),
                torch.as_tensor(data.targets, dtype=torch.float32), _weight_column(data))

    x, y, w = tensors(train)
    hx, hy, hw = tensors(held_out)

    def rms(xs, ys, ws) -> float:
        with torch.no_grad():
            return float(torch.sqrt((ws * ((_mean(student, xs) - ys) / std) ** 2).mean()))

    params = list(student.torch.mlp_extractor.policy_net.parameters()) + list(
        student.torch.action_net.parameters())
    optimizer = torch.optim.Adam(params, lr=learning_rate)
    rng = np.random.default_rng(seed)
    start, best, best_epoch, curve = _early_stopped(
        epochs, lambda: _epoch(optimizer, lambda idx: (w[idx] * ((_mean(student, x[idx]) - y[idx])
                                                                  / std) ** 2).mean(), len(x),
                               batch_size, rng),
        lambda: (rms(x, y, w), rms(hx, hy, hw)), lambda: copy.deepcopy(student.torch.state_dict()),
        student.torch.load_state_dict)
    return Fit(student, rms(x, y, w), best, start, best_epoch, curve, learning_rate,
               rms(hx, hy, torch.ones_like(hw)))


def _weight_column(data: Labelled) -> torch.Tensor:
    """(n, 1) the states' loss weights, ones where the labels carry none."""
    if data.weights is None:
        return torch.ones(len(data), 1)
    return torch.as_tensor(np.asarray(data.weights), dtype=torch.float32).reshape(-1, 1)


def _epoch(optimizer, loss, n: int, batch_size: int, rng) -> None:
    """One pass over ``n`` rows in shuffled minibatches (``loss(idx)``, a batch's loss)."""
    for idx in np.array_split(rng.permutation(n), max(1, n // batch_size)):
        optimizer.zero_grad()
        loss(idx).backward()
        optimizer.step()


def _early_stopped(epochs: int, one_epoch, errors, snapshot, load):
    """``one_epoch()`` ``epochs`` times, ``errors()`` (train, held-out) after each; the state
    with the lowest held-out error (epoch 0: as it started) is put back with ``load``.
    Returns the start's and the best held-out error, its epoch and the curve."""
    train, start = errors()
    best, best_epoch, best_state = start, 0, snapshot()
    curve = [(train, start)]
    for epoch in range(1, epochs + 1):
        one_epoch()
        curve.append(errors())
        if curve[-1][1] < best:
            best, best_epoch, best_state = curve[-1][1], epoch, snapshot()
    load(best_state)
    return start, best, best_epoch, curve


def actor_widths(policy: Policy) -> list[int]:
    """The units of each hidden layer of the policy's actor (SB3 keeps ``net_arch`` as a list
    or as a dict with ``pi``)."""
    arch = policy.torch.net_arch
    return [int(n) for n in (arch["pi"] if isinstance(arch, dict) else arch)]


def _residual_net(policy: Policy, width: int) -> torch.nn.Sequential:
    """One residual member: the policy's actor shape (its hidden layers, its activation) at
    ``width`` units, its head zero, so that it starts by changing nothing."""
    p = policy.torch
    layers, d = [], p.observation_space.shape[0]
    for _ in actor_widths(policy):
        layers += [torch.nn.Linear(d, width), p.activation_fn()]
        d = width
    head = torch.nn.Linear(d, p.action_space.shape[0])
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.zeros_(head.bias)
    return torch.nn.Sequential(*layers, head)


def with_residuals(policy: Policy, members: list[torch.nn.Sequential]) -> Policy:
    """``policy`` with the average of ``members`` (each a ``_residual_net``, in the policy's
    stds) added to its mean, as one SB3 actor: each member's units sit beside the policy's own
    in every hidden layer and read only the observation (first layer) or their own member's
    units, and the head adds their average scaled by the std. The policy's units are its own,
    unchanged, so the result opens wherever the policy does (``polish-dist eval``, ``run
    --init``)."""
    base = actor_widths(policy)
    width = members[0][0].out_features
    out = widen(policy, residual_width(policy, width, len(members)))
    state = out.torch.state_dict()
    std = torch.as_tensor(policy.numpy().std, dtype=torch.float32)
    hidden = [k for k in state if k.startswith("mlp_extractor.policy_net.") and
              k.endswith(".weight")]
    for layer, key in enumerate(sorted(hidden, key=lambda k: int(k.split(".")[2]))):
        w, b = state[key], state[key[:-len("weight")] + "bias"]
        w[base[layer]:] = 0.0  # (the added rows read nothing but their own member)
        for m, net in enumerate(members):
            rows = slice(base[layer] + m * width, base[layer] + (m + 1) * width)
            lin = net[2 * layer]
            if layer == 0:
                w[rows] = lin.weight.detach()
            else:
                cols = slice(base[layer - 1] + m * width, base[layer - 1] + (m + 1) * width)
                w[rows, cols] = lin.weight.detach()
            b[rows] = lin.bias.detach()
    head_w, head_b = state["action_net.weight"], state["action_net.bias"]
    for m, net in enumerate(members):
        cols = slice(base[-1] + m * width, base[-1] + (m + 1) * width)
        head_w[:, cols] = std[:, None] * net[-1].weight.detach() / len(members)
        head_b += std * net[-1].bias.detach() / len(members)
    out.torch.load_state_dict(state)
    return out


def residual_members(student: Policy, policy: Policy, members: int) -> list[torch.nn.Sequential]:
    """The ``members`` networks of ``student``, a ``with_residuals`` actor of ``policy``: its
    inverse, except that the members' head biases, which the actor keeps only as their sum,
    come back split alike (the same average, so the same function)."""
    base = actor_widths(policy)
    width = (actor_widths(student)[0] - base[0]) // members
    if width < 1 or base[0] + members * width != actor_widths(student)[0]:
        raise ValueError(f"the student's actor ({actor_widths(student)}) is not {policy} with "
                         f"{members} members beside it")
    state = student.torch.state_dict()
    std = torch.as_tensor(policy.numpy().std, dtype=torch.float32)
    hidden = sorted((k for k in state if k.startswith("mlp_extractor.policy_net.") and
                     k.endswith(".weight")), key=lambda k: int(k.split(".")[2]))
    own_bias = policy.torch.state_dict()["action_net.bias"]
    with torch.random.fork_rng():  # (shapes only: every weight is overwritten below)
        nets = [_residual_net(policy, width) for _ in range(members)]
    with torch.no_grad():
        for m, net in enumerate(nets):
            for layer, key in enumerate(hidden):
                rows = slice(base[layer] + m * width, base[layer] + (m + 1) * width)
                cols = (slice(None, policy.torch.observation_space.shape[0]) if layer == 0 else
                        slice(base[layer - 1] + m * width, base[layer - 1] + (m + 1) * width))
                net[2 * layer].weight.copy_(state[key][rows, cols])
                net[2 * layer].bias.copy_(state[key[:-len("weight")] + "bias"][rows])
            cols = slice(base[-1] + m * width, base[-1] + (m + 1) * width)
            net[-1].weight.copy_(state["action_net.weight"][:, cols] * members / std[:, None])
            net[-1].bias.copy_((state["action_net.bias"] - own_bias) / std)
    return nets


def scale_residuals(student: Policy, policy: Policy, scale: float) -> Policy:
    """``student``, a ``with_residuals`` actor of ``policy``, with its correction to the mean
    multiplied by ``scale`` (> 0; 1: the student itself). Why: a student regressed onto
    noisy offsets is shrunk toward zero where it is unsure, the squared error's optimum, while
    return near the mean is close to linear in the offset (docs/results.md: on the walking Ant
    policy one search's Q gains about linearly out to four times the student's offset), so the
    direction it learned is worth more than the length it dares. Only the head's columns that
    read the members and its bias's change are scaled; the policy's units stay its own."""
    if not scale > 0:
        raise ValueError(f"a residual scale must be > 0, not {scale:g}")
    base = actor_widths(policy)[-1]
    out = copy_policy(student)
    state = out.torch.state_dict()
    own = policy.torch.state_dict()["action_net.bias"]
    state["action_net.weight"][:, base:] *= scale
    state["action_net.bias"].copy_(own + scale * (state["action_net.bias"] - own))
    out.torch.load_state_dict(state)
    return out


def fit_residual(policy: Policy, train: Labelled, held_out: Labelled, epochs: int = 200,
                 learning_rate: float = 1e-3, batch_size: int = 256, seed: int = 0,
                 width: int = 64, members: int = 1,
                 start: list[torch.nn.Sequential] | None = None) -> Fit:
    """A residual on the policy's frozen mean: ``members`` networks of the actor's shape at
    ``width`` units, each regressed (its own initial weights and batches) onto the targets'
    offsets from the mean in the policy's stds, their average the correction. The epoch whose
    average has the lowest held-out error is kept (0: the policy itself).

    Why beside the policy rather than in it: regressing the policy's own weights moves a
    converged function everywhere at once (at 1e-3 further than the target asks in one epoch;
    at 1e-4 it has not converged in 100), while a residual starts at zero and can be trained at
    the rate it needs without touching the mean it corrects. Why several: a member's error on
    states it has not seen is partly its own initialisation and batches; their average keeps
    what they agree on, and the student acts on it at every step of an episode.

    ``start``: members to train on from (copies; ``residual_members`` of a correction kept
    earlier) instead of fresh ones, so that epoch 0 is that correction, not the policy."""
    mean = policy.numpy()
    std = mean.std

    def tensors(data: Labelled):
        obs = policy.obs_norm(data.obs) if policy.obs_norm is not None else data.obs
        return (torch.as_tensor(obs, dtype=torch.float32),
                torch.as_tensor((data.targets - mean.mean(data.obs)) / std, dtype=torch.float32),
                _weight_column(data))

    x, y, w = tensors(train)
    hx, hy, hw = tensors(held_out)
    with torch.random.fork_rng():  # (the members' initial weights, seeded here only)
        torch.manual_seed(seed)
        nets = ([_residual_net(policy, width) for _ in range(members)] if start is None
                else [copy.deepcopy(n) for n in start])
    optimizers = [torch.optim.Adam(n.parameters(), lr=learning_rate) for n in nets]
    rngs = [np.random.default_rng([seed, m]) for m in range(members)]

    def rms(xs, ys, ws) -> float:
        with torch.no_grad():
            return float(torch.sqrt((ws * (torch.stack([n(xs) for n in nets]).mean(0) - ys) ** 2)
                                    .mean()))

    def one_epoch():
        for net, optimizer, rng in zip(nets, optimizers, rngs):
            _epoch(optimizer, lambda idx, net=net: (w[idx] * (net(x[idx]) - y[idx]) ** 2).mean(),
                   len(x), batch_size, rng)

    def load(states):
        for net, state in zip(nets, states):
            net.load_state_dict(state)

    start, best, best_epoch, curve = _early_stopped(
        epochs, one_epoch, lambda: (rms(x, y, w), rms(hx, hy, hw)),
        lambda: [copy.deepcopy(n.state_dict()) for n in nets], load)
    return Fit(with_residuals(policy, nets), rms(x, y, w), best, start, best_epoch, curve,
               learning_rate, rms(hx, hy, torch.ones_like(hw)))


def residual_width(policy: Policy, width: int, members: int) -> int:
    """The hidden width of ``with_residuals``' actor (what a widened copy must have to take its
    weights); refused for an actor whose hidden layers differ in width, beside which the
    members' blocks would not line up."""
    base = actor_widths(policy)
    if len(set(base)) != 1:
        from polish_dist.errors import PolicyError

        raise PolicyError(f"a residual student: the policy's actor has hidden layers {base}; "
                          "residuals sit beside equal-width layers only")
    return base[0] + members * width

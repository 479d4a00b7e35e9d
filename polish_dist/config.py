"""Experiment configuration: YAML files, ``section.key=value`` overrides, validation, resume.

A config has nine sections. Every key has a default (the paper's scale on Hopper-v5), a YAML
file overrides some, ``section.key=value`` overrides (the CLI's flags and ``--set``, the API's
``overrides``: one path, ``with_overrides``) override those. Each section validates itself and
``Config`` checks what spans sections, before any Ray process starts: an unknown key, a value of
the wrong type or an impossible value (t > T, workers < 1, ...) raises ``ConfigError`` with one
line naming the key. ``resume_config`` says what a resumed run may change.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from polish_dist.algorithm.learning.settings import TrainConfig
from polish_dist.algorithm.numpy_policy import ACTIVATIONS
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.validation import MODES as VALIDATION_MODES
from polish_dist.errors import ConfigError, need


@dataclass(frozen=True)
class EnvConfig:
    id: str = "Hopper-v5"
    kwargs: dict = field(default_factory=dict)  # passed to gymnasium.make
    max_episode_steps: int = 1000  # T
    # Benchmarks only (the emulated cluster): the physics replaced by a calibrated wait of
    # this many seconds per step, so that many workers can share two cores; null: real physics.
    emulate_step_s: float | None = None

    def __post_init__(self):
        need(bool(self.id), "env.id", self.id, "must name a gymnasium env")
        need(self.max_episode_steps >= 1, "env.max_episode_steps", self.max_episode_steps,
             "must be >= 1")
        need(self.emulate_step_s is None or self.emulate_step_s > 0, "env.emulate_step_s",
             self.emulate_step_s, "must be > 0 or null")


@dataclass(frozen=True)
class PolicyConfig:
    init: str | None = None  # an SB3 PPO .zip to start from (else a fresh network)
    vecnormalize: str | None = None  # its VecNormalize statistics (default: found beside it)
    net_arch: list = field(default_factory=lambda: [64, 64])
    activation: str = "tanh"

    def __post_init__(self):
        need(all(isinstance(n, int) and n >= 1 for n in self.net_arch), "policy.net_arch",
             self.net_arch, "must be a list of layer widths >= 1")
        need(self.activation in ACTIVATIONS, "policy.activation", self.activation,
             f"must be one of {sorted(ACTIVATIONS)}")


@dataclass(frozen=True)
class AlgoConfig:
    iterations: int = 100
    segment_length: int = 32  # t: 1 with aggregate is DAgger, t = T is behavioural cloning
    rollouts: int = 1  # trajectories sampled from the policy per iteration (n)
    aggregate: bool = False  # train on the datasets of earlier iterations too
    # whose states the rollouts visit (the search from them is always around the policy in
    # use): "incumbent", the policy in use (the paper's), or "candidate", the last trained
    # weights even where validation undid them (the online form of DAgger's rounds, the
    # student's states labelled by an expert around the policy it would replace; the run still
    # hands back, evaluates and validates against the incumbent). Residual learner only.
    rollout_policy: str = "incumbent"

    def __post_init__(self):
        need(self.iterations >= 1, "algo.iterations", self.iterations, "must be >= 1")
        need(self.segment_length >= 1, "algo.segment_length", self.segment_length,
             "must be >= 1")
        need(self.rollouts >= 1, "algo.rollouts", self.rollouts, "must be >= 1")
        need(self.rollout_policy in ("incumbent", "candidate"), "algo.rollout_policy",
             self.rollout_policy, "must be 'incumbent' or 'candidate'")


# reset seeds per run seed in the validation draws: 10 million (a run of 1000 iterations of
# 20 episodes uses 20000)
VALIDATION_BLOCK = 10_000_000


def validation_first_seed(seed: int | None, run_seed: int) -> int:
    """``seed``, or where it is None, run seed ``run_seed``'s own block of validation resets:
    POLISH's gate and PPO's (``studies/ppo.GateSpec``) draw by this one rule."""
    return seed if seed is not None else VALIDATION_BLOCK * (run_seed + 1)


@dataclass(frozen=True)
class ValidationConfig:
    """Keep an iteration's training only if the new policy's mean action does at least as well
    as the policy it replaces on ``episodes`` episodes (reset seeds from ``seed``, apart from the
    evaluation's); otherwise the update is undone and the next iteration searches from the same
    policy again. ``episodes: 0``: always keep (the paper's). Measured in docs/results.md: without
    it every search setting that improves the policy quickly also drives it down later.
    ``algorithm/validation.py``: "paired" runs both policies on a fresh draw each iteration
    (2 x episodes episodes) and keeps the update if their mean difference is at least ``z``
    standard errors (a paired test; 0: any update no worse on the draw); "ratchet" runs the
    candidate on the same episodes every time against the best kept score."""

    mode: str = "paired"
    episodes: int = 20
    z: float = 1.0
    # the draws' first reset seed; None: each run seed its own block (``first_seed``), so the
    # seeds of a study don't share the episodes their gates decide on
    seed: int | None = None
    # paired: an update passing on its draw is kept only if it also passes with this many more
    # fresh episodes pooled in (0: none; each iteration's seed block is episodes + confirm long;
    # on gated PPO, Walker2d, 20 more kept half the updates and gained nothing: docs/results.md)
    confirm_episodes: int = 0

    def __post_init__(self):
        need(self.mode in VALIDATION_MODES, "validation.mode", self.mode,
             "must be 'paired' or 'ratchet'")
        need(self.confirm_episodes >= 0, "validation.confirm_episodes", self.confirm_episodes,
             "must be >= 0")
        need(not self.confirm_episodes or self.mode == "paired", "validation.confirm_episodes",
             self.confirm_episodes, "a confirmation is the paired check's: mode is "
             f"{self.mode!r}")
        need(self.z >= 0, "validation.z", self.z, "must be >= 0")
        need(self.episodes >= 0, "validation.episodes", self.episodes, "must be >= 0")
        need(self.seed is None or self.seed >= 0, "validation.seed", self.seed,
             "must be >= 0 (or null: one block per run seed)")

    def first_seed(self, run_seed: int) -> int:
        """The reset seed the draws of run seed ``run_seed`` start from: ``seed`` where given
        (runs made before the per-seed default kept 2000000), else a block of 10 million of
        the run seed's own, from 10 million on (clear of the evaluation's 1000000+ and the
        benches' 3000000-6999999)."""
        return validation_first_seed(self.seed, run_seed)


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = 5
    every: int = 1  # evaluate every this many iterations (and after the last)
    # Episode e starts from reset(seed + e) in every evaluation of every run, seed and method,
    # so evaluations differ only by the policy (a deterministic evaluation is brittle: changing
    # the start states alone moves it by hundreds on Hopper).
    seed: int = 1_000_000

    def __post_init__(self):
        need(self.episodes >= 0, "eval.episodes", self.episodes, "must be >= 0")
        need(self.every >= 1, "eval.every", self.every, "must be >= 1")
        need(self.seed >= 0, "eval.seed", self.seed, "must be >= 0")


@dataclass(frozen=True)
class RunConfig:
    """Where a run goes and how wide it runs: the settings a user changes from run to run."""
    workers: int = 2  # MCTS worker actors
    rollout_workers: int = 1
    seed: int = 0
    logdir: str = "runs/polish"
    address: str | None = None  # Ray cluster address; None starts a local instance
    num_cpus: int | None = None  # CPUs of the local instance (None: the machine's)
    # Checkpoints kept: the newest keep_checkpoints and the best evaluated one (null: all).
    keep_checkpoints: int | None = 3

    def __post_init__(self):
        need(self.workers >= 1, "run.workers", self.workers, "must be >= 1")
        need(self.rollout_workers >= 1, "run.rollout_workers", self.rollout_workers,
             "must be >= 1")
        need(self.seed >= 0, "run.seed", self.seed, "must be >= 0")
        need(bool(self.logdir), "run.logdir", self.logdir, "must be a directory path")
        need(self.num_cpus is None or self.num_cpus >= 1, "run.num_cpus", self.num_cpus,
             "must be >= 1 or null")
        need(self.keep_checkpoints is None or self.keep_checkpoints >= 1,
             "run.keep_checkpoints", self.keep_checkpoints, "must be >= 1 or null (keep all)")


@dataclass(frozen=True)
class SchedulingConfig:
    """How segments and start states travel between the roles (results are the same for any
    of these; only the time changes)."""
    # Segments per call: null sizes batches from the measured segment time so Ray's per-call
    # cost stays a few percent of the search (short segments); 1: one call per segment.
    segment_batch: int | None = None
    pipeline: bool = True  # start a segment's search as soon as the rollout reaches its start
    # A rollout streams its start states at most this often, several per item when they come
    # faster (t = 1 reaches one every step, and each stream item costs Ray ~0.5 ms); 0: each
    # start state its own item.
    stream_interval_s: float = 0.005

    def __post_init__(self):
        need(self.segment_batch is None or self.segment_batch >= 1, "scheduling.segment_batch",
             self.segment_batch, "must be >= 1 or null")
        need(self.stream_interval_s >= 0, "scheduling.stream_interval_s",
             self.stream_interval_s, "must be >= 0")


@dataclass(frozen=True)
class FaultToleranceConfig:
    """When a lost or hung call is re-run, and when the run gives up (docs/reliability.md)."""
    segment_timeout_s: float = 900.0  # a segment running longer is cancelled and re-run
    call_timeout_s: float = 900.0  # the longest any other remote call may take
    max_retries: int = 3  # re-runs of a failed or timed-out call before the run stops

    def __post_init__(self):
        need(self.segment_timeout_s > 0, "fault_tolerance.segment_timeout_s",
             self.segment_timeout_s, "must be > 0")
        need(self.call_timeout_s > 0, "fault_tolerance.call_timeout_s", self.call_timeout_s,
             "must be > 0")
        need(self.max_retries >= 0, "fault_tolerance.max_retries", self.max_retries,
             "must be >= 0")


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=RunConfig)
    scheduling: SchedulingConfig = field(default_factory=SchedulingConfig)
    fault_tolerance: FaultToleranceConfig = field(default_factory=FaultToleranceConfig)

    def __post_init__(self):  # what no single section can check
        T = self.env.max_episode_steps
        need(self.algo.segment_length <= T, "algo.segment_length", self.algo.segment_length,
             f"must be <= env.max_episode_steps = {T} (t = T is behavioural cloning)")
        # a shift target moves the policy's mean by the last draw's preference only, dropping
        # the refinements' own move: refined searches are fitted
        need(self.search.refinements == 0 or self.train.target_form == "fit",
             "search.refinements", self.search.refinements,
             f"needs train.target_form = fit (got {self.train.target_form!r})")
        # the policy learner's undo drops the candidate with its data and optimizer state; the
        # residual learner keeps every row as an absolute target, so rows from a candidate's
        # states stay valid after its correction is undone
        need(self.algo.rollout_policy == "incumbent" or self.train.learner == "residual",
             "algo.rollout_policy", self.algo.rollout_policy,
             f"needs train.learner = residual (got {self.train.learner!r})")

    def to_dict(self) -> dict:
        return asdict(self)

    def replace(self, **overrides) -> "Config":
        """``cfg.replace(**{"run.workers": 4})``: a validated copy with dotted-key overrides."""
        return with_overrides(self, list(overrides.items()))


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}


def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(Config)
    return {name: hints[name] for name in SECTIONS}


def _check_type(key: str, value, hint):
    """Coerce ``value`` to ``hint`` where that's lossless (int -> float), else ConfigError."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_type(key, value, arg)
            except ConfigError:
                pass
        names = " or ".join("null" if a is type(None) else getattr(a, "__name__", str(a))
                            for a in args)
        raise ConfigError(f"config key {key} = {value!r}: expected {names}")
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 and 1.0e9 (no dot or sign) as text
            try:
                return float(value)
            except ValueError:
                pass
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is list or origin is list:
        if isinstance(value, (list, tuple)):
            return list(value)
    elif hint is dict or origin is dict:
        if isinstance(value, dict):
            return dict(value)
    else:
        return value
    name = getattr(hint, "__name__", str(hint))
    raise ConfigError(f"config key {key} = {value!r}: expected {name}, got "
                      f"{type(value).__name__}")


def _build_section(name: str, cls, values: dict):
    if not isinstance(values, dict):
        raise ConfigError(f"config section {name!r} must be a mapping, got {values!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(f"unknown config key {name}.{key} (known: {', '.join(sorted(known))})")
    kwargs = {k: _check_type(f"{name}.{k}", v, hints[k]) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config section {name}: {exc}") from None


def parse_override(text: str) -> tuple[list[str], object]:
    """``"section.key=value"`` -> (["section", "key"], the value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"bad override {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"bad override value in {text!r}: {exc}") from None
    return _split_key(key.strip()), value


def _split_key(dotted: str) -> list[str]:
    path = dotted.split(".")
    if len(path) != 2 or not all(path):
        raise ConfigError(f"bad config key {dotted!r}: expected section.key (e.g. "
                          "search.simulations)")
    return path


# Keys a config no longer has, with the one value they ever had in a shipped config, an ablation
# or a test. A saved run's config (and any file) may still state that value; another is refused,
# since the run it describes can't be reproduced.
REMOVED_KEYS = {"algo.aggregate_window": None, "train.lr_schedule": "constant",
                "train.ppo_clip": 0.2, "policy.log_std_init": 0.0, "eval.deterministic": True,
                "run.max_in_flight": None, "search.min_target_std": 1e-3,
                "train.min_target_std": 1e-3, "train.residual_scale": 1.0}
# what to use instead, where a removed key's job is done by another
REMOVED_FOR = {"train.residual_scale": "train.target_scale (it scales each row's offset from "
                                       "its own searching policy before the fit)"}


# Keys that moved to another section: the old name still reads (saved runs' configs hold it,
# and a file written from a current config plus an old key holds both).
MOVED_KEYS = {"run.emulate_step_s": "env.emulate_step_s",
              "algo.validation": "validation.mode",
              **{f"algo.validation_{k}": f"validation.{k}" for k in ("episodes", "z", "seed")},
              **{f"run.{k}": f"scheduling.{k}"
                 for k in ("segment_batch", "pipeline", "stream_interval_s")},
              **{f"run.{k}": f"fault_tolerance.{k}"
                 for k in ("segment_timeout_s", "call_timeout_s", "max_retries")}}


def _new_name(dotted: str) -> str:
    return MOVED_KEYS.get(dotted, dotted)


def _move_renamed(data: dict) -> None:
    for old, new in MOVED_KEYS.items():
        (old_section, old_key), (section, key) = old.split("."), new.split(".")
        values = data.get(old_section)
        if not isinstance(values, dict) or old_key not in values:
            continue
        value = values.pop(old_key)
        target = data.setdefault(section, {})
        if not isinstance(target, dict):
            continue  # (reported when the section is built)
        default = {f.name: f.default for f in dataclasses.fields(_section_types()[section])}[key]
        if key in target and target[key] not in (value, default):
            if value != default:
                raise ConfigError(f"config keys {old} = {value!r} and {new} = "
                                  f"{target[key]!r} differ ({old} is the old name of {new})")
            continue  # the old key at the default says nothing
        target[key] = value


def _drop_removed(data: dict) -> None:
    for dotted, value in REMOVED_KEYS.items():
        section, key = dotted.split(".")
        values = data.get(section)
        if not isinstance(values, dict) or key not in values:
            continue
        if values[key] != value:
            instead = f"; use {REMOVED_FOR[dotted]}" if dotted in REMOVED_FOR else ""
            raise ConfigError(f"config key {dotted} = {values[key]!r} was removed; only its "
                              f"old default {value!r} is accepted (and ignored){instead}")
        del values[key]


def from_dict(data: dict | None, overrides=()) -> Config:
    """A validated config from nested dicts and ``overrides``: ``"section.key=value"``
    strings (the value parsed as YAML) and ``("section.key", value)`` pairs (typed values, as
    the CLI's flags give them)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in (data or {}).items()}
    _move_renamed(data)
    for item in overrides:
        if isinstance(item, str):
            (section, key), value = parse_override(item)
        else:
            (section, key), value = _split_key(item[0]), item[1]
        section, key = _new_name(f"{section}.{key}").split(".")
        if section not in SECTIONS:
            raise ConfigError(f"unknown config section {section!r} in override "
                              f"{section}.{key} (known: {', '.join(SECTIONS)})")
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ConfigError(f"config section {section!r} must be a mapping")
        data[section][key] = value
    _drop_removed(data)
    for section in data:
        if section not in SECTIONS:
            raise ConfigError(f"unknown config section {section!r} (known: {', '.join(SECTIONS)})")
    types_ = _section_types()
    built = {name: _build_section(name, types_[name], data.get(name) or {}) for name in SECTIONS}
    return Config(**built)


def with_overrides(config: Config, overrides) -> Config:
    """A validated copy of ``config`` with ``overrides`` (as ``from_dict`` takes them): the
    one override path of the CLI, the API and every study."""
    return from_dict(config.to_dict(), overrides)


def read_yaml(path: str | Path, _seen: tuple = ()) -> dict:
    """A config file as nested dicts. ``extends: other.yaml`` (relative to the file) merges the
    other file underneath, so variants (BC, DAgger) state only what they change."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    if path.resolve() in _seen:
        raise ConfigError(f"config file {path} extends itself")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        first = " ".join(str(exc).split())
        raise ConfigError(f"invalid YAML in {path}: {first}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of sections, got "
                          f"{type(data).__name__}")
    base = data.pop("extends", None)
    if base is None:
        return data
    merged = read_yaml(path.parent / base, _seen + (path.resolve(),))
    for section, values in data.items():
        if isinstance(values, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **values}
        else:
            merged[section] = values
    return merged



def load_config(path: str | Path | None = None, overrides=()) -> Config:
    """Defaults, then the YAML file (if any), then the overrides; validated."""
    return from_dict(read_yaml(path) if path is not None else {}, overrides)


def dump_config(c: Config) -> str:
    return yaml.safe_dump(c.to_dict(), sort_keys=False)


# What a resumed run may change: how long it runs and where/how wide, not what it computes.
RESUMABLE_KEYS = ("algo.iterations", "run.logdir", "run.address", "run.num_cpus", "run.workers",
                  "run.rollout_workers", "run.keep_checkpoints",
                  "fault_tolerance.segment_timeout_s", "fault_tolerance.call_timeout_s",
                  "fault_tolerance.max_retries")


def config_differences(saved: Config, given: Config) -> list[tuple[str, object, object]]:
    """``(key, saved value, given value)`` for each key outside ``RESUMABLE_KEYS`` whose value
    differs: what makes ``given`` another run than ``saved``."""
    s, g = saved.to_dict(), given.to_dict()
    return [(f"{section}.{key}", s[section][key], g[section][key])
            for section in s for key in s[section]
            if f"{section}.{key}" not in RESUMABLE_KEYS and s[section][key] != g[section][key]]


def resume_config(saved: Config, given: Config) -> Config:
    """The run's saved config with the given values of ``RESUMABLE_KEYS``; any other key that
    differs is refused (it would not be the same run)."""
    differences = config_differences(saved, given)
    if differences:
        dotted, old, new = differences[0]
        raise ConfigError(
            f"--resume: config key {dotted} = {new!r} differs from the run's {old!r}; resume "
            "with the run's own config (omit --config) or start a new run in another --logdir")
    g = given.to_dict()
    return saved.replace(**{k: g[k.split(".")[0]][k.split(".")[1]] for k in RESUMABLE_KEYS})

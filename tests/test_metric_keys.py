"""Metric names are defined once (``polish_dist/metric_keys.py``): no module spells one out, so a
renamed metric can't leave a study reading a name nothing writes. That every name a writer is
said to write is in its metrics file is checked where a run and a PPO run are made
(tests/test_run.py, tests/test_ppo_baselines.py)."""

import io
import re
import tokenize
from pathlib import Path

from polish_dist import metric_keys as mk

KEY = re.compile(r"(time|eval|train|search|segments|env_steps|rollout|validation)/\w+")


def test_no_module_spells_out_a_metric_name():
    found = []
    for path in Path("polish_dist").rglob("*.py"):
        if path.name == "metric_keys.py":
            continue
        for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
            if tok.type == tokenize.STRING and not tok.string.lstrip("rbuRBU").startswith(
                    ("f", "F")):
                value = tok.string.strip("rbuRBU")[1:-1]
                if KEY.fullmatch(value):
                    found.append(f"{path}:{tok.start[0]} {value}")
    assert not found, found


def test_the_names_are_distinct_and_the_writers_sets_hold_only_defined_names():
    defined = {v for k, v in vars(mk).items() if k.isupper() and isinstance(v, str)
               and KEY.fullmatch(v)}
    names = [k for k, v in vars(mk).items() if isinstance(v, str) and v in defined]
    assert len(names) == len(defined)  # one constant per name
    assert mk.RUN_KEYS | mk.GATED_PPO_KEYS | mk.TENSORBOARD_ONLY == defined
    assert mk.PPO_KEYS < mk.GATED_PPO_KEYS


def test_train_keys_are_the_training_calls_fields():
    import dataclasses

    from polish_dist.algorithm.learning.train_stats import TrainStats

    fields = {f.name for f in dataclasses.fields(TrainStats)}
    # the decision and PPO's gate counts are written beside the training call's fields
    others = {mk.TRAIN_ACCEPTED, mk.TRAIN_VALIDATION_CHECKS, mk.TRAIN_VALIDATION_KEPT}
    for key in {v for v in mk.RUN_KEYS | mk.GATED_PPO_KEYS if v.startswith(mk.TRAIN_PREFIX)}:
        assert key in others or key.removeprefix(mk.TRAIN_PREFIX) in fields, key

"""The config a person can hold in their head: every knob set somewhere that runs, old names of
moved knobs still read, removed knobs refused unless they state their old default."""

import dataclasses
import re
import typing
from pathlib import Path

import pytest
import yaml

from polish_dist.config import (MOVED_KEYS, REMOVED_KEYS, SECTIONS, Config, config_differences,
                                from_dict, load_config)
from polish_dist.errors import ConfigError


def _knobs() -> list[str]:
    hints = typing.get_type_hints(Config)
    return [f"{s}.{f.name}" for s in SECTIONS for f in dataclasses.fields(hints[s])]


def _set_in_yaml(data, out: set) -> None:
    """Dotted keys a config file sets (sections of keys), or an ablation lists (overrides)."""
    if isinstance(data, dict):
        for section, values in data.items():
            if section in SECTIONS and isinstance(values, dict):
                out |= {f"{section}.{k}" for k in values}
            else:
                _set_in_yaml(values, out)
    elif isinstance(data, list):
        for item in data:
            if isinstance(item, str) and "=" in item:
                out.add(item.split("=", 1)[0].strip())
            else:
                _set_in_yaml(item, out)


def test_every_knob_is_set_by_a_shipped_config_an_ablation_a_study_or_a_test():
    used: set[str] = set()
    for path in Path("configs").rglob("*.yaml"):
        _set_in_yaml(yaml.safe_load(path.read_text()), used)
    code = "\n".join(p.read_text() for p in [*Path("tests").glob("*.py"),
                                             *Path("polish_dist/studies").glob("*.py"),
                                             *Path("polish_dist/commands").glob("*.py")]
                     if p.name != "test_config.py")
    unused = []
    for knob in _knobs():
        section, key = knob.split(".")
        # a dotted override, a section's dict ("run": {... "key": ...}), or a keyword of the
        # section's settings class (SearchConfig(key=...))
        if knob in used or knob in code or re.search(rf"[\"']{key}[\"']\s*:|\b{key}=", code):
            continue
        unused.append(knob)
    assert not unused, f"knobs nothing sets: {unused}"
    # the config grows only by what a study measures (69: search.refinements and
    # refine_temperature, the iterated-sampling expert of the learnable-expert work; 70:
    # train.target_scale, the sign-flip control; 72: search.smooth_samples and smooth_scale,
    # the neighbourhood-scored expert; 77: train.learner, residual_members, residual_epochs,
    # weigh_by and residual_scale, the residual learner that bench step and bench expert's
    # students measured; 76: residual_scale removed, target_scale does its job; 77:
    # validation.confirm_episodes, measured on the gated PPO's kept falls; 78:
    # algo.rollout_policy, POLISH searching its last candidate's states, the online form of
    # the offline student's DAgger rounds)
    assert len(_knobs()) <= 78


def test_a_removed_knob_names_what_replaced_it():
    # a saved run's config at the old default still reads; another value is refused in one
    # line that names the key, its value and what to use instead
    assert from_dict({"train": {"residual_scale": 1.0}}).train.target_scale == 1.0
    with pytest.raises(ConfigError) as err:
        from_dict({"train": {"learner": "residual", "residual_scale": 4.0}})
    message = str(err.value)
    assert "train.residual_scale = 4.0 was removed" in message
    assert "use train.target_scale" in message and "\n" not in message


def test_a_moved_knob_reads_under_its_old_name():
    old = from_dict({"run": {"emulate_step_s": 0.003}})
    assert old.env.emulate_step_s == 0.003
    assert from_dict({}, ["run.emulate_step_s=0.004"]).env.emulate_step_s == 0.004
    with pytest.raises(ConfigError, match="run.emulate_step_s .* differ"):
        from_dict({"run": {"emulate_step_s": 0.003}, "env": {"emulate_step_s": 0.002}})
    assert set(MOVED_KEYS.values()) <= set(_knobs())


def test_validation_keys_read_under_their_old_algo_names(tmp_path):
    saved = tmp_path / "config.yaml"
    saved.write_text(yaml.safe_dump({"algo": {"iterations": 3, "validation": "ratchet",
                                              "validation_episodes": 7, "validation_z": 0.5,
                                              "validation_seed": 11}}))
    c = load_config(saved)
    assert (c.algo.iterations, c.validation.mode, c.validation.episodes, c.validation.z,
            c.validation.seed) == (3, "ratchet", 7, 0.5, 11)
    assert from_dict({}, ["algo.validation_episodes=0"]).validation.episodes == 0
    with pytest.raises(ConfigError, match="validation.mode = 'always'"):
        from_dict({}, ["algo.validation=always"])


def test_a_saved_run_from_before_the_grouping_reads_the_same(tmp_path):
    # run.json/config.yaml of runs made when scheduling and fault tolerance sat in `run`
    saved = tmp_path / "config.yaml"
    saved.write_text(yaml.safe_dump({"run": {
        "workers": 4, "seed": 3, "segment_batch": 2, "pipeline": False,
        "stream_interval_s": 0.01, "segment_timeout_s": 30.0, "call_timeout_s": 60.0,
        "max_retries": 1}}))
    c = load_config(saved)
    assert (c.run.workers, c.run.seed) == (4, 3)
    assert (c.scheduling.segment_batch, c.scheduling.pipeline,
            c.scheduling.stream_interval_s) == (2, False, 0.01)
    assert (c.fault_tolerance.segment_timeout_s, c.fault_tolerance.call_timeout_s,
            c.fault_tolerance.max_retries) == (30.0, 60.0, 1)
    assert from_dict({}, ["run.max_retries=5"]).fault_tolerance.max_retries == 5
    with pytest.raises(ConfigError, match="scheduling.segment_batch = 0"):
        from_dict({}, ["run.segment_batch=0"])


def test_a_removed_knob_loads_at_its_old_default_and_is_refused_otherwise(tmp_path):
    # a saved run's config.yaml from before the knob went
    saved = tmp_path / "config.yaml"
    saved.write_text(yaml.safe_dump({"train": {"lr_schedule": "constant", "ppo_clip": 0.2},
                                     "algo": {"aggregate_window": None}}))
    assert load_config(saved) == load_config(None)
    with pytest.raises(ConfigError, match="train.lr_schedule = 'linear' was removed"):
        from_dict({}, ["train.lr_schedule=linear"])
    assert not set(REMOVED_KEYS) & set(_knobs())


def test_an_old_name_beside_the_new_one_at_its_default_wins():
    # a file written from a current config (env.emulate_step_s: null) plus the old key, and an
    # override of the old name on a whole config: both mean the old key's value
    both = from_dict({"env": {"emulate_step_s": None}, "run": {"emulate_step_s": 0.003}})
    assert both.env.emulate_step_s == 0.003
    assert from_dict({}).replace(**{"run.emulate_step_s": 0.002}).env.emulate_step_s == 0.002
    stale = from_dict({"env": {"emulate_step_s": 0.003}, "run": {"emulate_step_s": None}})
    assert stale.env.emulate_step_s == 0.003


def test_refined_search_with_a_shift_target_is_refused():
    """A shift target keeps only the last draw's preference, so it would drop the refinements'
    move: the config says which key to change instead of training toward the wrong target."""
    from polish_dist.config import Config
    from polish_dist.errors import ConfigError

    with pytest.raises(ConfigError, match=r"search.refinements = 2: needs train.target_form = fit"):
        Config().replace(**{"search.refinements": 2})
    fit = Config().replace(**{"search.refinements": 2, "train.target_form": "fit"})
    assert fit.search.refinements == 2


def test_each_run_seed_draws_its_own_validation_episodes_unless_one_seed_is_given():
    c = load_config(None)
    assert c.validation.seed is None
    firsts = [c.validation.first_seed(s) for s in range(3)]
    assert len(set(firsts)) == 3 and min(firsts) >= 10_000_000  # clear of the benches' seeds
    # a block holds every iteration's draws of a long run
    assert firsts[1] - firsts[0] >= 1000 * c.validation.episodes
    given = load_config(None, ["validation.seed=2000000"])
    assert {given.validation.first_seed(s) for s in range(3)} == {2_000_000}
    with pytest.raises(ConfigError, match="validation.seed"):
        load_config(None, ["validation.seed=-1"])


def test_a_confirmation_is_the_paired_checks_and_not_negative():
    c = load_config(None, ["validation.confirm_episodes=20"])
    assert c.validation.confirm_episodes == 20 and load_config(None).validation.confirm_episodes == 0
    with pytest.raises(ConfigError, match=r"validation.confirm_episodes = -1: must be >= 0"):
        load_config(None, ["validation.confirm_episodes=-1"])
    with pytest.raises(ConfigError, match=r"validation.confirm_episodes = 20: .*'ratchet'"):
        load_config(None, ["validation.mode=ratchet", "validation.confirm_episodes=20"])


def test_the_walking_ant_recipe_config_is_the_measured_dagger_run():
    # configs/ant_zoo_dagger.yaml states docs/results.md's best Ant result as a run a user can
    # start; it must be that run's config but for where it runs, its seed and its draws.
    shipped = load_config("configs/ant_zoo_dagger.yaml")
    run_dir = Path("docs/results/figure2_k128_residual_candidate_dagger_zoo/Ant-v5/dagger/seed_0")
    measured = load_config(run_dir / "config.yaml")
    # config_differences leaves out what a resume may change (where and how wide it runs, and
    # its length, checked apart); a new run also draws its own seed and validation episodes
    differ = [key for key, _, _ in config_differences(measured, shipped)
              if key not in ("run.seed", "validation.seed")]
    assert differ == []
    assert shipped.algo.iterations == measured.algo.iterations
    assert measured.algo.segment_length == 1 and measured.train.learner == "residual"

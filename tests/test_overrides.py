"""Dotted command-line overrides (``tamarl train ... mappo.lr=1e-3 run.seeds=5``): parsed as
YAML, validated exactly like the config file, and an unknown name refused in one line that names
its section and the nearest valid name."""

import os

import pytest

from tamarl_jax.checks import ConfigError, suggest
from tamarl_jax.train.config import apply_overrides, from_dict, load_config, parse_override

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")


def test_values_parse_as_yaml_with_exponent_floats_as_numbers():
    assert parse_override("mappo.lr=1e-3") == (["mappo", "lr"], 1e-3)  # YAML 1.1 reads 1e-3 as a string
    assert parse_override("mappo.hidden=[64, 64]") == (["mappo", "hidden"], [64, 64])
    assert parse_override("run.gif=false") == (["run", "gif"], False)
    assert parse_override("env.schedule.time_window=40") == (["env", "schedule", "time_window"], 40)
    assert parse_override("algo=mappo") == (["algo"], "mappo")
    assert parse_override("scheduler.mode=learned") == (["scheduler", "mode"], "learned")  # not a number
    assert parse_override("mappo.lr=inf")[1] == float("inf")  # a number, which the field's check refuses


def test_overrides_set_the_fields_of_every_section():
    base, base_run = load_config(TINY)
    mcfg, rcfg = load_config(TINY, overrides=["mappo.lr=1e-3", "run.seeds=5", "mappo.hidden=[16]",
                                              "env.schedule.time_window=40", "safety.tau=0.3", "algo=mappo"])
    assert (mcfg.lr, rcfg.seeds, mcfg.hidden, mcfg.safety.tau, mcfg.algo) == (1e-3, 5, (16,), 0.3, "mappo")
    assert mcfg.env_overrides["schedule"] == {"time_window": 40} and not mcfg.topology_state  # mappo's switches
    assert base.lr != 1e-3 and base_run.seeds != 5
    # the later of two overrides of one field wins; the parsed mapping itself is not changed
    data = {"mappo": {"lr": 0.1}}
    assert apply_overrides(data, ["mappo.lr=0.2", "mappo.lr=0.3"]) == {"mappo": {"lr": 0.3}}
    assert data == {"mappo": {"lr": 0.1}}
    off, _ = load_config(TINY, algo="maddpg", overrides=["offpolicy.actor_lr=3e-4"])
    assert off.actor_lr == 3e-4


@pytest.mark.parametrize("override, message", [
    ("mappo.lrr=1", r"unknown field mappo\.lrr \(did you mean 'lr'\?\)"),
    ("mapo.lr=1", r"unknown top-level field 'mapo' \(did you mean 'mappo'\?\)"),
    ("run.seedss=2", r"unknown field run\.seedss \(did you mean 'seeds'\?\)"),
    ("safety.tua=0.3", r"unknown field safety\.tua \(did you mean 'tau'\?\)"),
    ("mappo.lr=-1", r"mappo\.lr must be > 0, got -1"),
    ("mappo.lr=x", r"mappo\.lr must be > 0, got 'x'"),
    ("run.seeds=0", r"run\.seeds must be an integer >= 1, got 0"),
    ("mappo.lr=inf", r"mappo\.lr must be > 0, got inf"),
    ("mappo.gamma=nan", r"mappo\.gamma must be in \(0, 1\], got nan"),
    ("mappo.lr", r"must be key=value"),
    ("mappo=1", r"name a field of mappo"),
    ("mappo.lr.x=1", r"mappo\.lr has no fields"),
    ("algo.x=1", r"algo has no fields"),
    ("algo=mapo", r"algo must be one of .* got 'mapo' \(did you mean 'mappo'\?\)"),
    ("mappo.lr=[1", r"not valid YAML"),
])
def test_a_bad_override_is_one_line_naming_the_field(override, message):
    with pytest.raises(ConfigError, match=message) as e:
        load_config(TINY, overrides=[override])
    assert "\n" not in str(e.value)


def test_the_suggestion_is_the_nearest_name_or_nothing():
    assert suggest("num_env", ["num_envs", "num_updates"]) == " (did you mean 'num_envs'?)"
    assert suggest("zzz", ["num_envs", "num_updates"]) == ""


def test_yaml_boolean_words_stay_words():
    """YAML 1.1 reads off / on / yes / no as booleans: an override keeps them as the word
    (safety.mode=off selects the mode), and a flag given such a word is refused by its check."""
    assert parse_override("safety.mode=off") == (["safety", "mode"], "off")
    assert parse_override("run.gif=false") == (["run", "gif"], False)
    assert from_dict({}, overrides=["safety.mode=off"])[0].safety.mode == "off"
    with pytest.raises(ConfigError, match=r"run\.gif must be true or false, got 'no'"):
        from_dict({}, overrides=["run.gif=no"])

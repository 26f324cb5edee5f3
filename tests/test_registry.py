"""The algorithm table: the CLI, the config loader, the log columns and the device rule read it,
and a new algorithm is one module (here: an actor update written in this file) plus one row,
trained end to end by ``tamarl train``."""

import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tamarl_jax import cli
from tamarl_jax.algos import networks as nets
from tamarl_jax.algos import on_policy, registry
from tamarl_jax.algos.losses import value_loss
from tamarl_jax.checks import ConfigError
from tamarl_jax.train import runner
from tamarl_jax.train.config import RunConfig, load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")


def a2c_update(cfg, actor, critic, tx, params, opt_state, vn, batch, key, n_arms, aux_loss=None):
    """A2C: one full-batch gradient step on -mean(log pi(u) A) + the value loss."""
    def loss(p):
        mean, log_std = actor.apply(p["actor"], batch.obs)
        logp = nets.squashed_log_prob(mean, log_std, batch.u)
        pg = -jnp.mean(logp * batch.advantage)
        v, _ = value_loss(p, cfg, critic, vn, batch)
        return pg + v, pg

    (total, pg), g = jax.value_and_grad(loss, has_aux=True)(on_policy.trainable(params))
    upd, opt_state = tx.update(g, opt_state, on_policy.trainable(params))
    new = optax.apply_updates(on_policy.trainable(params), upd)
    return {**params, **new}, opt_state, {"a2c_loss": total, "a2c_pg": pg}


A2C = on_policy.ActorUpdate(policy=lambda actor: actor.apply,
                            init_params=lambda actor, key, obs, n: actor.init(key, obs),
                            init_opt=lambda tx, params: tx.init(params), update=a2c_update)
ROW = registry.Algorithm("a2c", on_policy.MAPPOConfig, lambda cfg, env=None: on_policy.make_train(cfg, A2C, env),
                         switches={"topology_state": False, "topology_reward": False, "dynamic_discount": False},
                         metric_keys=("a2c_loss", "a2c_pg"))


@pytest.fixture
def a2c(monkeypatch):
    monkeypatch.setitem(registry.TABLE, ROW.name, ROW)
    return ROW


def test_the_table_names_every_algorithm_once_with_its_section_and_switches():
    names = registry.names()
    assert len(names) == len(set(names)) == 14
    for name in names:
        cfg = registry.config_for(name)
        ta = name.startswith("ta_")
        assert cfg.algo == name and cfg.topology_state == cfg.topology_reward == cfg.dynamic_discount == ta
        assert registry.config_section(name) in registry.sections()
        assert registry.log_keys(name)[:2] == ("update", "env_steps")
    assert registry.config_for("ta_masac").dual_pool and not registry.config_for("masac").dual_pool
    with pytest.raises(ConfigError, match="algo must be one of"):
        registry.config_for("qmix")
    with pytest.raises(ConfigError, match="registered already"):
        registry.register(registry.get("mappo"))
    with pytest.raises(ConfigError, match="takes a MAPPOConfig"):
        registry.make_train(dataclasses.replace(registry.config_for("maddpg"), algo="mappo"))


def test_the_device_rule_and_the_cli_choices_come_from_the_table(a2c, tmp_path):
    mappo, happo = registry.config_for("mappo", num_envs=4), registry.config_for("happo", num_envs=4)
    auto = RunConfig(devices="auto")
    assert runner._devices(happo, auto) == 1  # not multi-device: one device under "auto"
    assert registry.get(mappo.algo).multi_device and not registry.get(happo.algo).multi_device
    assert runner._devices(registry.config_for("a2c", num_envs=4), auto) == 1
    args = cli._parse(["train", "--algo", "a2c", "mappo.lr=1e-3", "--seeds", "1", "run.gif=false"])
    assert args.algo == "a2c" and args.overrides == ["mappo.lr=1e-3", "run.gif=false"]
    with pytest.raises(SystemExit):
        cli._parse(["eval", "--policy", "reach", "mappo.lr=1"])  # overrides belong to train
    # an unknown algorithm: one line listing the table's names, the registered one among them
    assert cli.main(["train", "--config", TINY, "--algo", "a2cc", "--out", str(tmp_path / "x")]) == 2
    with pytest.raises(ConfigError, match=r"got 'a2cc' \(did you mean 'a2c'\?\)"):
        load_config(TINY, algo="a2cc")


def test_a_row_with_a_section_of_its_own_gets_that_section(monkeypatch):
    """An algorithm with its own config class and YAML section: the loader takes the section and
    checks its fields."""
    @dataclasses.dataclass(frozen=True)
    class TinyConfig(registry.CommonConfig):
        SECTION = "tinyalgo"
        width: int = 3

        def validate(self):
            self.check_common().need(self.width >= 1, "width", ">= 1")
            return self

    row = registry.Algorithm("tiny_algo", TinyConfig, lambda cfg, env=None: None)
    monkeypatch.setitem(registry.TABLE, row.name, row)
    mcfg, _ = load_config(TINY, algo="tiny_algo", overrides=["tinyalgo.width=5"])
    assert isinstance(mcfg, TinyConfig) and mcfg.width == 5
    with pytest.raises(ConfigError, match=r"unknown field tinyalgo.widht \(did you mean 'width'\?\)"):
        load_config(TINY, algo="tiny_algo", overrides=["tinyalgo.widht=5"])
    with pytest.raises(ConfigError, match=r"tinyalgo.width must be >= 1, got 0"):
        load_config(TINY, algo="tiny_algo", overrides=["tinyalgo.width=0"])


def test_a_registered_algorithm_trains_through_tamarl_train(a2c, tmp_path):
    """One module (the A2C update above) plus one row: ``tamarl train --algo a2c`` trains it, its
    own metrics land in metrics.csv, the dotted overrides in results.json, and its update is its
    own (after the same rollout, the parameters differ from PPO's)."""
    out = tmp_path / "a2c"
    overrides = ["mappo.lr=1e-3", "mappo.num_envs=2", "mappo.rollout_len=8", "mappo.minibatch_size=32",
                 "mappo.hidden=[8]", "run.chunk_updates=1", "run.eval_every=0", "run.eval_episodes=1", "run.gif=false"]
    rc = cli.main(["train", "--config", TINY, "--algo", "a2c", "--seeds", "1", "--steps", "32", "--out", str(out),
                   "--no-progress", *overrides])
    assert rc == 0
    res = json.load(open(out / "results.json"))
    assert res["config"]["algo"] == "a2c" and res["config"]["mappo"]["lr"] == 1e-3 and res["updates"] == 2
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 2 and all(np.isfinite(float(r["a2c_loss"])) for r in rows) and "clip_frac" not in rows[0]
    mcfg, rcfg = load_config(TINY, algo="a2c", seeds=1, overrides=overrides)
    ppo = dataclasses.replace(mcfg, algo="mappo")
    keys = runner.seed_keys(rcfg)
    s_a2c, _ = runner.build(mcfg).chunk(1)(runner.build(mcfg).init(keys))
    s_ppo, _ = runner.build(ppo).chunk(1)(runner.build(ppo).init(keys))
    la, lp = jax.tree.leaves(s_a2c.params["actor"]), jax.tree.leaves(s_ppo.params["actor"])
    assert any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lp))

"""Checkpoints (exact round trip, exact resume) and the ``tamarl`` CLI end to end on the tiny config."""

import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tamarl_jax.cli import main
from tamarl_jax.train import build, load_config, run_training
from tamarl_jax.train import checkpoint as ckpt
from tamarl_jax.train.runner import seed_keys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "configs", "train_tiny.yaml")


@pytest.fixture(scope="module")
def short_tiny(tmp_path_factory):
    """train_tiny.yaml with 3-schedule-step episodes (plumbing only: checkpoints, resume, CLI
    files), written to a YAML file; returns its path."""
    import yaml

    with open(TINY) as f:
        data = yaml.safe_load(f)
    data["env"]["schedule"] = {"time_window": 3}
    path = tmp_path_factory.mktemp("cfg") / "tiny_short.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def assert_trees_equal(a, b):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def test_checkpoint_round_trip_is_exact(tmp_path, short_tiny):
    mcfg, rcfg = load_config(short_tiny)
    b = build(mcfg)
    keys = seed_keys(rcfg)
    state = b.init(keys)
    mgr = ckpt.manager(str(tmp_path / "ck"))
    meta = {"update": 0, "note": "x", "history": [{"a": 1.5}]}
    ckpt.save(mgr, 0, state, meta)
    restored, meta2, step = ckpt.restore(str(tmp_path / "ck"), jax.eval_shape(b.init, keys))
    assert step == 0 and meta2 == meta
    assert_trees_equal(state, restored)
    # placed as the fresh state is (uncommitted): a program compiled for one runs the other
    total = jax.jit(lambda t: sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(t)))
    assert float(total(state)) == float(total(restored)) and total._cache_size() == 1
    assert not any(x.committed for x in jax.tree.leaves(restored))
    assert not any(p.name.endswith(".orbax-checkpoint-tmp") for p in (tmp_path / "ck").iterdir())


def test_resume_reproduces_uninterrupted_run(tmp_path, short_tiny, monkeypatch):
    """One run cut by its wall-clock budget at a chunk boundary, then resumed, ends with the same
    state, metrics and evaluation as the uninterrupted run; resuming with another config fails.
    The cut run evaluates after its one chunk (eval_every 2) and takes that evaluation as its
    final one instead of running it twice."""
    from tamarl_jax.train import callbacks, runner

    mcfg, rcfg = load_config(short_tiny)
    rcfg = dataclasses.replace(rcfg, eval_every=0, gif=False)
    quiet = lambda s: None
    straight = run_training(mcfg, rcfg, str(tmp_path / "a"), log=quiet)
    ticks = iter(range(0, 10**6, 100))
    clock = lambda: float(next(ticks))  # each reading 100 s later: the budget of 250 s allows one chunk
    budget = dataclasses.replace(rcfg, max_wall_s=250.0, eval_every=2)
    calls = []
    real_eval = runner.run_eval
    counted = lambda *a, **k: calls.append(a[0]) or real_eval(*a, **k)
    for module in (runner, callbacks):  # the final evaluation and the periodic one
        monkeypatch.setattr(module, "run_eval", counted)
    cut = run_training(mcfg, budget, str(tmp_path / "c"), log=quiet, clock=clock)
    for module in (runner, callbacks):
        monkeypatch.setattr(module, "run_eval", real_eval)
    assert len(calls) == 1 and [e["update"] for e in cut["evals"]] == [2]
    assert cut["updates"] == rcfg.chunk_updates == 2 and cut["updates_planned"] == 4
    assert "max_wall_s" in cut["stopped_early"] and straight["stopped_early"] is None
    assert ckpt.latest_step(str(tmp_path / "c" / "checkpoints")) == 2
    other = dataclasses.replace(mcfg, clip_eps=0.2)
    with pytest.raises(ValueError, match="different config"):
        run_training(other, rcfg, str(tmp_path / "c"), resume=True, log=quiet)
    done = run_training(mcfg, rcfg, str(tmp_path / "c"), resume=True, log=quiet)
    like = jax.eval_shape(build(mcfg).init, seed_keys(rcfg))
    sa, _, step_a = ckpt.restore(str(tmp_path / "a" / "checkpoints"), like)
    sc, _, step_c = ckpt.restore(str(tmp_path / "c" / "checkpoints"), like)
    assert step_a == step_c == 4
    assert_trees_equal(sa, sc)
    assert done["final_eval"] == straight["final_eval"]
    rows = lambda d: list(csv.DictReader(open(tmp_path / d / "metrics.csv")))
    ra, rc = rows("a"), rows("c")
    assert len(ra) == len(rc) == 4 * rcfg.seeds
    assert [r["loss"] for r in ra] == [r["loss"] for r in rc]


def _tensorboard_scalars(directory) -> dict:
    """{tag: [(step, value), ...]} read back from the TFRecord event files in ``directory``."""
    import struct

    from tensorboardX.proto import event_pb2

    out = {}
    for f in sorted(directory.iterdir()):
        data = f.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            ev = event_pb2.Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def test_cli_train_and_eval_end_to_end(tmp_path, capsys, short_tiny):
    out = tmp_path / "run"
    assert main(["train", "--config", short_tiny, "--out", str(out), "--steps", "128", "--tensorboard"]) == 0
    text = capsys.readouterr().out
    assert "update 2/2" in text
    assert "final evaluation: 2 layouts (seed 12345) x 2 seeds, deterministic and stochastic policy" in text
    for f in ("metrics.csv", "evals.csv", "results.json", "reward_curve.png", "rollout.gif"):
        assert (out / f).stat().st_size > 0, f
    assert (out / "reward_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "rollout.gif").read_bytes()[:3] == b"GIF"
    res = json.loads((out / "results.json").read_text())
    assert res["updates"] == 2 and res["env_steps_per_seed"] == 128
    for k in ("entanglement_rate", "completion_rate", "idle_rate", "eval_reward", "c1_violations"):
        assert len(res["final_eval"][k]["per_seed"]) == 2
    fe = res["final_eval"]
    parts = [fe[f"reward_{t}"]["per_seed"] for t in ("local", "precision", "safety", "collab", "topo_local")]
    np.testing.assert_allclose(np.sum(parts, axis=0), fe["eval_reward"]["per_seed"], rtol=1e-4, atol=1e-4)
    assert all(v <= 0 for v in fe["reward_topo_local"]["per_seed"] + fe["reward_safety"]["per_seed"])
    # the labelled summary: one row per metric, deterministic and stochastic mean +- std over seeds
    c = fe["completion_rate"]
    cell = f"{c['mean']:.1f} +- {c['std']:.1f} %"
    from tamarl_jax.train.report import LABEL_WIDTH

    assert f"  {'completion':{LABEL_WIDTH}s}{cell:>18s}" in text
    assert "C3 shape violations /episode" in text and "train_reward" not in text
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["update"]) for r in rows] == [1, 1, 2, 2] and [int(r["seed"]) for r in rows] == [0, 1, 0, 1]
    ev_rows = list(csv.DictReader(open(out / "evals.csv")))  # one row per (update, seed), plain numbers
    assert [(int(r["update"]), int(r["seed"])) for r in ev_rows] == [(2, 0), (2, 1)]
    assert [float(r["completion_rate"]) for r in ev_rows] == c["per_seed"]
    # TensorBoard: every update's training scalars and the final evaluation, indexed by env steps
    tb = _tensorboard_scalars(out / "tensorboard")
    assert [s for s, _ in tb["train/loss"]] == [64, 128]
    np.testing.assert_allclose(tb["train/loss"][1][1], np.mean([float(r["loss"]) for r in rows[2:]]), rtol=1e-6)
    assert tb["eval/completion_rate"] == [(128, pytest.approx(c["mean"], rel=1e-6))]
    assert tb["eval_stochastic/completion_rate"][0][1] == pytest.approx(fe["stochastic_completion_rate"]["mean"], rel=1e-6)
    assert ckpt.latest_step(str(out / "checkpoints")) == 2

    # a second run into the same directory is refused unless --resume or --force
    assert main(["train", "--config", short_tiny, "--out", str(out), "--steps", "128"]) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds a run (checkpoints up to update 2); pass --resume" in err and "--force" in err
    assert main(["train", "--config", short_tiny, "--out", str(out), "--resume", "--force"]) == 2
    assert "give one of them" in capsys.readouterr().err

    # evaluation from the run directory, its checkpoints/ folder, a step folder, or --step
    evals = []
    for i, where in enumerate([[str(out)], [str(out / "checkpoints")], [str(out / "checkpoints" / "2")],
                               [str(out), "--step", "2"]]):
        ev = tmp_path / f"eval{i}.json"
        assert main(["eval", "--checkpoint", *where, "--out", str(ev)]) == 0
        evals.append(json.loads(ev.read_text()))
    assert all(e["update"] == 2 and e["eval_reward"] == fe["eval_reward"]["per_seed"] for e in evals)
    assert evals[0]["safety"]["mode"] == "off" and "backup_rate" not in evals[0]
    assert "completion" in capsys.readouterr().out
    # the same checkpoint behind the layer's backup stage alone: in these 3-step episodes no pair
    # comes near |Lk| = 0.45, so the stage never acts, the metrics are the run's own and the
    # layer's rates are added at 0
    ev = tmp_path / "eval_backup.json"
    assert main(["eval", "--checkpoint", str(out), "--safety", "active", "--safety-constraint", "none",
                 "--backup-tau", "0.45", "--out", str(ev)]) == 0
    eb = json.loads(ev.read_text())
    assert (eb["safety"]["mode"], eb["safety"]["constraint"], eb["safety"]["backup_tau"]) == ("active", "none", 0.45)
    assert eb["backup_rate"] == [0.0, 0.0] and eb["intervention_rate"] == [0.0, 0.0]
    np.testing.assert_allclose(eb["eval_reward"], fe["eval_reward"]["per_seed"], rtol=1e-5)
    assert eb["completion_rate"] == fe["completion_rate"]["per_seed"]
    assert "safety layer active, constraint none, backup at 0.45" in capsys.readouterr().out
    assert main(["eval", "--checkpoint", str(out), "--step", "1"]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint of update 1 in" in err and "it holds updates [2]" in err
    assert main(["eval", "--checkpoint", str(out / "checkpoints" / "2"), "--step", "1"]) == 2
    assert "is the checkpoint of update 2, but --step 1 was given" in capsys.readouterr().err

    fig = tmp_path / "cmp.png"
    assert main(["compare", str(out), str(out), "--labels", "a,b", "--out", str(fig)]) == 0
    text = capsys.readouterr().out
    want = f"a: final eval completion {sum(res['final_eval']['completion_rate']['per_seed']) / 2:.1f}%"
    assert want in text and fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["compare", str(out), "--labels", "a,b", "--out", str(fig)]) == 2
    assert "labels: 2 given for 1 run directories" in capsys.readouterr().err
    assert main(["compare", str(tmp_path), "--out", str(fig)]) == 2
    assert "no metrics.csv" in capsys.readouterr().err

    # the experiments notebook, in a real kernel, on this run
    from tests.notebook import run_notebook, text_output

    nb_out = text_output(run_notebook("experiments.ipynb", tmp_path, env={"TAMARL_RUNS": str(tmp_path)}))
    from tamarl_jax.train.stats import mean_ci

    m, lo, hi = mean_ci(c["per_seed"])
    assert "1 finished runs under" in nb_out and f"completion % {m:.1f} [{lo:.1f}, {hi:.1f}]" in nb_out
    assert (tmp_path / "experiments_compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # --force replaces the run
    assert main(["train", "--config", short_tiny, "--out", str(out), "--steps", "128", "--force"]) == 0
    assert not (out / "tensorboard").exists()
    assert json.loads((out / "results.json").read_text())["final_eval"] == fe


def test_shipped_configs_are_found_by_name_from_any_directory(tmp_path, monkeypatch):
    from tamarl_jax.cli import parser
    from tamarl_jax.train.config import config_names, resolve_config

    monkeypatch.chdir(tmp_path)
    names = config_names()
    assert {"simple", "tiny", "simple_hour", "simple_hour_scratch", "simple_hour_backup"} <= set(names)
    # the backup-stage hour config is the from-scratch hour config with its safety layer changed
    # and without the entropy bonus (the config its figures were measured with)
    scratch, backup = load_config("simple_hour_scratch"), load_config("simple_hour_backup")
    assert backup[0].safety.mode == "active" and backup[0].safety.backup_tau == 0.45
    assert scratch[0].ent_coef == 0.01 and backup[0].ent_coef == 0.0
    assert (dataclasses.replace(backup[0], safety=scratch[0].safety, ent_coef=scratch[0].ent_coef), backup[1]) == scratch
    # the hour config is the main job's residual policy behind its stage, longer, with 5 seeds
    hour, main = load_config("simple_hour"), load_config("simple")
    assert hour[0].residual == main[0].residual == "reach" and hour[0].safety == main[0].safety
    assert hour[1].seeds == 5 and hour[0].lr_schedule == "linear"
    from tamarl_jax.envs.config import CONFIG_DIR

    for form in ("simple", "train_simple", "train_simple.yaml", "configs/train_simple.yaml"):
        path = resolve_config(form)
        assert os.path.isabs(path) and path == os.path.join(CONFIG_DIR, "train_simple.yaml")
    mcfg, rcfg = load_config()  # the default: what `tamarl train` trains
    assert (mcfg, rcfg) == load_config(TINY.replace("train_tiny", "train_simple"))
    with pytest.raises(ValueError, match="give a YAML path, or the name of a shipped config: " + ", ".join(names)):
        resolve_config("simpel")
    (tmp_path / "simple").write_text("algo: mappo\n")  # a file of that name in the working directory wins
    assert load_config("simple")[0].algo == "mappo"
    train_help = parser()._subparsers._group_actions[0].choices["train"].format_help()
    assert all(n in " ".join(train_help.split()) for n in names)


def test_cli_rejects_bad_config_and_arguments(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    for text, message in [("algo: ta_mappo\nmappo: {clip_eps: 2.0}\n", "mappo.clip_eps must be in (0, 1)"),
                          ("mappo: {learning_rate: 0.1}\n", "unknown field mappo.learning_rate"),
                          ("run: {eval_every: 3, chunk_updates: 2}\n", "run.eval_every must be a multiple"),
                          ("run: {max_wall_s: -1}\n", "run.max_wall_s must be a number of seconds >= 0")]:
        bad.write_text(text)
        assert main(["train", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
        assert message in capsys.readouterr().err
    assert main(["train", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err
    assert main(["train", "--config", TINY, "--algo", "qmix", "--out", str(tmp_path / "o")]) == 2
    assert "algo must be one of ['mappo', 'ta_mappo'," in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--config", TINY, "--seeds", "0"])
    assert "--seeds must be a positive integer" in capsys.readouterr().err
    assert main(["train", "--config", TINY, "--time-budget", "-5", "--out", str(tmp_path / "o")]) == 2
    assert "--time-budget must be a positive number of seconds" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(tmp_path / "nothing")]) == 2
    assert f"no such directory: {tmp_path / 'nothing'}" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["eval", "--checkpoint", str(tmp_path / "empty")]) == 2
    assert f"no checkpoint in {tmp_path / 'empty' / 'checkpoints'} (give a run directory" in capsys.readouterr().err
    assert not (tmp_path / "empty" / "checkpoints").exists()
    assert main(["eval", "--policy", "reach", "--step", "3"]) == 2
    assert "--step selects a checkpoint of a run" in capsys.readouterr().err
    assert main(["eval", "--policy", "reach", "--backup-tau", "20"]) == 2
    assert "safety.backup_tau must be null (off) or a number in (0, 10), got 20.0" in capsys.readouterr().err
    assert main(["eval", "--policy", "reach", "--safety-constraint", "none", "--backup-tau", "none"]) == 2
    assert 'safety.backup_tau must be set (a number in (0, 10)) with constraint "none"' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["eval", "--policy", "reach", "--backup-tau", "high"])
    assert "--backup-tau must be a number in (0, 10) or 'none', got 'high'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_prints_nothing_from_its_imports(tmp_path):
    """A fresh ``tamarl`` process that imports the training stack and the environment (here to
    refuse a missing config) writes only its error: mujoco-mjx's notice about its optional Warp
    backend, printed on import when Warp is absent, is dropped."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "tamarl_jax.cli", "train", "--config", str(tmp_path / "none.yaml")],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith(f"tamarl train: error: config file not found: {tmp_path / 'none.yaml'} (give")
    assert "warp" not in out.stderr.lower()


def test_scripted_baseline_evaluation_matches_a_direct_rollout(simple_reach_states):
    """``evaluate_scripted`` reports, per layout, the metrics of the first done step of the same
    policy rolled out directly from ``reset_to`` on the evaluation layouts; the CLI's baseline
    names are the module's and select the scheduler rule."""
    from tamarl_jax import cli
    from tamarl_jax.envs import eval_layouts
    from tamarl_jax.envs import scripted
    from tamarl_jax.train.evaluate import evaluate_scripted

    from tamarl_jax.algos import registry

    assert cli.BASELINES == scripted.BASELINES
    # --algo is checked against the registry when the config loads (parsing imports no JAX)
    with pytest.raises(ValueError, match=r"algo must be one of \[" + ", ".join(repr(n) for n in registry.names())):
        load_config("tiny", algo="qmix")
    for name in scripted.BASELINES:
        env_b, _ = scripted.make_baseline(name, "simple")
        assert env_b.cfg.schedule.rule == ("nearest" if name == "reach" else name)
    with pytest.raises(ValueError, match="policy must be one of"):
        scripted.make_baseline("rrt", "simple")
    env, _, step = simple_reach_states
    pol = scripted.reach_policy(env)
    got = evaluate_scripted(env, pol, 2, seed=3)
    lay = eval_layouts(env, 2, 3)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    act = jax.jit(pol)
    for i in range(2):
        s = env.reset_to(jax.tree.map(lambda x: x[i], lay), keys[i])
        for _ in range(env.max_episode_steps):
            s = step(s, act(s.pipeline_state))
            if float(s.done) > 0:
                break
        for k in ("completion_rate", "episode_entangle_events", "idle_rate", "episode_return_eval"):
            np.testing.assert_allclose(np.asarray(got[k])[0, i], np.asarray(s.metrics[k]), rtol=1e-5, atol=1e-6)

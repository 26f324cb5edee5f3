"""Training sharded over several devices (``train.sharding``), on 4 host CPU devices made by
``--xla_force_host_platform_device_count=4`` in a subprocess (the flag must be set before JAX
starts): the environment batch really is split across the devices, a run cut after one chunk
on 4 devices resumes on 1, and the resumed run's second chunk (one device) equals the
uninterrupted 4-device run's (the sharded update is the single-device update of the same global
batch), to float32 rounding."""

import os
import subprocess
import sys
import textwrap

import pytest

from tamarl_jax.train.config import RunConfig, TrainConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent('''
    import dataclasses, json, os, sys
    import jax, numpy as np, yaml
    from jax.sharding import PartitionSpec as P
    from tamarl_jax.train import build, load_config, run_training
    from tamarl_jax.train import checkpoint as ckpt
    from tamarl_jax.train.runner import seed_keys
    from tamarl_jax.train.sharding import DeviceError, make_mesh

    out = sys.argv[1]
    assert len(jax.devices()) == 4, jax.devices()
    data = yaml.safe_load(open(os.path.join(sys.argv[2], "configs", "train_tiny.yaml")))
    data["env"]["schedule"] = {"time_window": 3}
    cfg = os.path.join(out, "tiny.yaml")
    open(cfg, "w").write(yaml.safe_dump(data))
    mcfg, rcfg = load_config(cfg)
    rcfg = dataclasses.replace(rcfg, eval_every=0, gif=False, eval_episodes=2)
    assert mcfg.num_envs % 4 == 0 and mcfg.num_updates == 2 * rcfg.chunk_updates
    quiet = lambda s: None
    b = build(mcfg)
    keys = seed_keys(rcfg)

    # the placement: env arrays split 4 ways along the env axis, the parameters replicated
    sh = b.shardings(keys, 4)
    state = b.init_on(sh)(keys)
    leaf = jax.tree.leaves(state.env_state)[0]
    assert leaf.sharding.spec == P(None, "data") and len(leaf.sharding.device_set) == 4
    assert {s.data.shape[1] for s in leaf.addressable_shards} == {mcfg.num_envs // 4}
    assert len({s.device for s in leaf.addressable_shards}) == 4
    w = jax.tree.leaves(state.params)[0]
    assert w.sharding.is_fully_replicated and len(w.sharding.device_set) == 4
    s2, _ = b.chunk(rcfg.chunk_updates, sh)(state)
    assert jax.tree.leaves(s2.env_state)[0].sharding == leaf.sharding  # the chunk keeps the layout

    # 4 devices uninterrupted; 4 devices cut after one chunk (each clock reading 100 s after the
    # last: the budget of 250 s allows one chunk), then resumed on 1 device
    straight = run_training(mcfg, dataclasses.replace(rcfg, devices=4), os.path.join(out, "a"), log=quiet)
    ticks = iter(range(0, 10**6, 100))
    cut = run_training(mcfg, dataclasses.replace(rcfg, devices=4, max_wall_s=250.0), os.path.join(out, "c"),
                       log=quiet, clock=lambda: float(next(ticks)))
    assert cut["updates"] == rcfg.chunk_updates, cut["updates"]
    done = run_training(mcfg, dataclasses.replace(rcfg, devices=1), os.path.join(out, "c"), resume=True, log=quiet)
    assert done["updates"] == mcfg.num_updates and len(done["devices"]) == 1 and len(straight["devices"]) == 4
    like = jax.eval_shape(b.init, keys)
    sa, _, _ = ckpt.restore(os.path.join(out, "a", "checkpoints"), like)
    sc, _, _ = ckpt.restore(os.path.join(out, "c", "checkpoints"), like)
    err = max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
              for x, y in zip(jax.tree.leaves(sa.params), jax.tree.leaves(sc.params)))
    print(json.dumps({"max_param_diff": err}))
    # float32 rounding of the partitioned reductions: 1.2e-7 measured (2-core CPU, JAX 0.10.2)
    assert err <= 6e-7, err
    np.testing.assert_array_equal(np.asarray(sa.env_steps), np.asarray(sc.env_steps))
    try:
        make_mesh(3, mcfg.num_envs)
    except DeviceError as e:
        assert "multiple of run.devices = 3" in str(e), e
    else:
        raise AssertionError("3 devices accepted for a batch of %d envs" % mcfg.num_envs)
    print("ok")
''')


def test_training_sharded_over_four_devices_resumes_on_one(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip())
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), ROOT], env=env, capture_output=True, text=True,
                       timeout=1200)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout[-3000:] + r.stderr[-3000:]


def test_device_counts_are_validated():
    with pytest.raises(TrainConfigError, match="run.devices must be an integer >= 1"):
        RunConfig(devices=0).validate()
    import jax

    from tamarl_jax.train.sharding import DeviceError, make_mesh

    n = len(jax.devices())
    with pytest.raises(DeviceError, match=rf"run.devices must be an integer in \[1, {n}\]"):
        make_mesh(n + 1, 8 * (n + 1))


def test_auto_devices_are_one_host_device_per_core_reduced_to_divide_the_batch(monkeypatch):
    """run.devices "auto": before JAX starts, one CPU device per core is requested (in a fresh
    process), not once the backends run; the count used is the largest that divides num_envs."""
    fresh = textwrap.dedent('''
        from tamarl_jax.train.sharding import cpu_cores, request_host_devices
        assert request_host_devices()
        import jax
        assert len(jax.devices("cpu")) == cpu_cores(), (jax.devices(), cpu_cores())
        print("ok")
    ''')
    running = textwrap.dedent('''
        import jax
        from tamarl_jax.train.sharding import request_host_devices
        n = len(jax.devices("cpu"))  # starts the backends
        assert not request_host_devices() and len(jax.devices("cpu")) == n == 1
        print("ok")
    ''')
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "host_platform_device_count" not in f)
    env = {k: v for k, v in os.environ.items() if k != "JAX_NUM_CPU_DEVICES"}
    env.update(JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
    for script in (fresh, running):
        r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout[-3000:] + r.stderr[-3000:]

    import jax

    from tamarl_jax.train import sharding

    monkeypatch.setattr(jax, "devices", lambda *a: ["d0", "d1", "d2", "d3"])
    assert [sharding.resolve_devices("auto", e) for e in (8, 6, 7, 64)] == [4, 3, 1, 4]
    assert sharding.resolve_devices(2, 8) == 2
    RunConfig(devices="auto").validate()
    with pytest.raises(TrainConfigError, match='run.devices must be an integer >= 1 or "auto"'):
        RunConfig(devices="all").validate()

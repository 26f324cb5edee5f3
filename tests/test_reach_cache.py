"""The reach tables' disk cache (envs/reach.py): a table read back from disk equals the settled
one bit for bit, the key changes with the arm model, the settling time, the float width and the
compiler flags, an unreadable, truncated or misshapen file is recomputed, an unwritable cache
warns once, and an empty TAMARL_CACHE_DIR turns the cache off."""

import dataclasses
import io
import os

import numpy as np
import pytest

from tamarl_jax import physics as P
from tamarl_jax.envs import reach

SETTLE_S = 0.5  # a short settle: the test checks the cache, not the table's accuracy


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TAMARL_CACHE_DIR", str(tmp_path))
    reach._single_arm_table.cache_clear()
    yield tmp_path
    reach._single_arm_table.cache_clear()


def _fields(t):
    return [np.asarray(getattr(t, f.name)) for f in dataclasses.fields(t)]


def test_a_table_read_from_disk_equals_the_settled_one(cache, monkeypatch):
    p = P.RodParams(n_arms=2)
    settled = reach.reach_table(p, SETTLE_S)
    files = list(cache.glob("reach-*.npz"))
    assert len(files) == 1 and not list(cache.glob("*.tmp"))
    reach._single_arm_table.cache_clear()

    def no_settling(*a):
        raise AssertionError("the table was settled again instead of read from the cache")

    monkeypatch.setattr(reach, "_settle_shapes", no_settling)
    # another arm count is the same single-arm model: the same file
    loaded = reach.reach_table(dataclasses.replace(p, n_arms=4), SETTLE_S)
    for a, b in zip(_fields(settled), _fields(loaded)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_the_key_follows_the_model_the_settling_time_the_float_width_and_the_compiler(monkeypatch):
    import jax

    q = P.RodParams(n_arms=1)
    key = reach._cache_key(q, SETTLE_S)
    assert key == reach._cache_key(P.RodParams(n_arms=1), SETTLE_S)
    assert key != reach._cache_key(dataclasses.replace(q, damping=3.0), SETTLE_S)
    assert key != reach._cache_key(dataclasses.replace(q, kappa_max=20.0), SETTLE_S)
    assert key != reach._cache_key(q, 2 * SETTLE_S)
    flags = os.environ.get("XLA_FLAGS", "")
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=1")
    assert key != reach._cache_key(q, SETTLE_S)
    # the host device count is not part of it: the settle runs on one device
    monkeypatch.setenv("XLA_FLAGS", (flags + " --xla_force_host_platform_device_count=4").strip())
    assert key == reach._cache_key(q, SETTLE_S)
    monkeypatch.undo()
    assert key == reach._cache_key(q, SETTLE_S)
    x64 = jax.config.jax_enable_x64
    try:
        jax.config.update("jax_enable_x64", not x64)
        assert key != reach._cache_key(q, SETTLE_S)
    finally:
        jax.config.update("jax_enable_x64", x64)


def _truncated_npz(n_nodes):
    buf = io.BytesIO()
    np.savez(buf, shapes=np.ones((25, n_nodes, 3)))
    return buf.getvalue()[:100]  # starts like a zip file, ends before its directory


@pytest.mark.parametrize("content", ["not an npz file", "truncated", "misshapen"])
def test_an_unreadable_truncated_or_misshapen_file_is_recomputed_and_replaced(cache, monkeypatch, content):
    q = P.RodParams(n_arms=1)
    path = cache / f"reach-{reach._cache_key(q, SETTLE_S)}.npz"
    if content == "misshapen":
        np.savez(path, shapes=np.zeros((3, q.n_nodes, 3)))
    elif content == "truncated":
        path.write_bytes(_truncated_npz(q.n_nodes))
    else:
        path.write_bytes(content.encode())
    rows = len(reach.BENDS) * len(reach.EXTENSIONS)
    # a stand-in for the settling: tips on a known grid, so the table's fields are known
    shapes = np.zeros((rows, q.n_nodes, 3), np.float32)
    shapes[:, -1, 0] = np.arange(rows) * 0.01
    shapes[:, -1, 2] = -0.4
    calls = []
    monkeypatch.setattr(reach, "_settle_shapes", lambda *a: calls.append(a) or shapes)
    t = reach.reach_table(q, SETTLE_S)
    assert len(calls) == 1
    np.testing.assert_allclose(np.asarray(t.radial), np.arange(rows) * 0.01, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(t.depth), np.full(rows, 0.4, np.float32))
    with np.load(path) as f:
        np.testing.assert_array_equal(f["shapes"], shapes)
    assert not list(cache.glob("*.tmp"))


def _stand_in(q, settle_s):
    return np.zeros((len(reach.BENDS) * len(reach.EXTENSIONS), q.n_nodes, 3), np.float32)


def test_an_unwritable_cache_warns_once_and_still_gives_the_table(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory should be")
    monkeypatch.setenv("TAMARL_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setattr(reach, "_settle_shapes", _stand_in)
    monkeypatch.setattr(reach, "_WARNED", [])
    reach._single_arm_table.cache_clear()
    try:
        with pytest.warns(UserWarning, match="could not be written"):
            t = reach.reach_table(P.RodParams(n_arms=1), SETTLE_S)
        assert np.asarray(t.shape).shape == (25, P.RodParams().n_nodes, 3)
        reach._single_arm_table.cache_clear()
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")
            reach.reach_table(P.RodParams(n_arms=1), SETTLE_S)  # the second failure is silent
    finally:
        reach._single_arm_table.cache_clear()


def test_a_write_that_fails_part_way_leaves_no_partial_file(cache, monkeypatch):
    def refuse(src, dst):
        raise OSError("rename refused")

    monkeypatch.setattr(reach, "_settle_shapes", _stand_in)
    monkeypatch.setattr(reach, "_WARNED", [])
    monkeypatch.setattr(reach.os, "replace", refuse)
    with pytest.warns(UserWarning, match="rename refused"):
        reach.reach_table(P.RodParams(n_arms=1), SETTLE_S)
    assert not any(cache.iterdir())


def test_an_empty_cache_dir_turns_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a cache falling through to a relative path would land here
    monkeypatch.setenv("TAMARL_CACHE_DIR", "")
    assert reach.cache_dir() is None
    monkeypatch.delenv("TAMARL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert reach.cache_dir() == tmp_path / "xdg" / "tamarl_jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert reach.cache_dir() == tmp_path / "home" / ".cache" / "tamarl_jax"
    reach._single_arm_table.cache_clear()
    monkeypatch.setenv("TAMARL_CACHE_DIR", "")
    monkeypatch.setattr(reach, "_settle_shapes", _stand_in)
    reach.reach_table(P.RodParams(n_arms=1), SETTLE_S)
    reach._single_arm_table.cache_clear()
    assert not any(tmp_path.rglob("*"))

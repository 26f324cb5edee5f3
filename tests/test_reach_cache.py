"""The reach tables' disk cache (envs/reach.py): a table read back from disk equals the settled
one bit for bit, the key changes with the arm model and the settling time, an unreadable or
misshapen file is recomputed, and an empty TAMARL_CACHE_DIR turns the cache off."""

import dataclasses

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


def test_the_key_follows_the_model_and_the_settling_time():
    q = P.RodParams(n_arms=1)
    key = reach._cache_key(q, SETTLE_S)
    assert key == reach._cache_key(P.RodParams(n_arms=1), SETTLE_S)
    assert key != reach._cache_key(dataclasses.replace(q, damping=3.0), SETTLE_S)
    assert key != reach._cache_key(dataclasses.replace(q, kappa_max=20.0), SETTLE_S)
    assert key != reach._cache_key(q, 2 * SETTLE_S)


@pytest.mark.parametrize("content", [b"not an npz file", "misshapen"])
def test_an_unreadable_or_misshapen_file_is_recomputed_and_replaced(cache, monkeypatch, content):
    q = P.RodParams(n_arms=1)
    path = cache / f"reach-{reach._cache_key(q, SETTLE_S)}.npz"
    if content == "misshapen":
        np.savez(path, shapes=np.zeros((3, q.n_nodes, 3)))
    else:
        path.write_bytes(content)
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
    np.testing.assert_array_equal(np.load(path)["shapes"], shapes)


def test_an_empty_cache_dir_turns_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv("TAMARL_CACHE_DIR", "")
    assert reach.cache_dir() is None
    monkeypatch.delenv("TAMARL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert reach.cache_dir() == tmp_path / "tamarl_jax"
    reach._single_arm_table.cache_clear()
    monkeypatch.setenv("TAMARL_CACHE_DIR", "")
    rows = len(reach.BENDS) * len(reach.EXTENSIONS)
    monkeypatch.setattr(reach, "_settle_shapes", lambda q, s: np.zeros((rows, q.n_nodes, 3), np.float32))
    reach.reach_table(P.RodParams(n_arms=1), SETTLE_S)
    reach._single_arm_table.cache_clear()
    assert not any(tmp_path.rglob("*"))

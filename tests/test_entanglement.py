"""What the status calls entangled, on constructed shapes and motions with known answers:
straight crossings never (the Gauss integral of two straight segments is a solid angle below
2 pi, so |Lk| < 1/2), wraps from just past half a turn, events that start and end with the
wrap, and a three-arm weave whose pairwise Lk is small but whose braid word is not trivial."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings, strategies as st

from tamarl_jax import topology as T
from tamarl_jax.envs.metrics import entangle_onsets
from tamarl_jax.topology.braid_reference import braid_equal, is_trivial
from tests.curves import coiled_arm, hanging_arm

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)
CFG = T.TopoConfig()
features = jax.jit(lambda arms, br: T.topo_features(arms, br, CFG))


def status_of(arms, br=0):
    return int(features(jnp.asarray(np.stack(arms), jnp.float32), br).status)


@SETTINGS
@given(st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12))
def test_two_straight_segments_never_entangle(c):
    """Any two straight arms (random end points) are never ENTANGLED: |Lk| < 1/2 for two straight
    segments (tests/test_gauss.py), whatever their discretisation."""
    c = np.asarray(c).reshape(4, 3)
    a = np.linspace(c[0], c[1], 9)
    b = np.linspace(c[2], c[3], 9)
    sa, sb = np.linspace(c[0], c[1], 201), np.linspace(c[2], c[3], 201)
    if np.min(np.linalg.norm(sa[:, None] - sb[None], axis=-1)) < 2e-2:
        return  # (nearly) intersecting segments: Lk jumps by 1 there and is undefined
    assert status_of([a, b]) != T.ENTANGLED


def test_cross_once_and_part_again_is_not_an_event():
    """Arm 1's tip sweeps across in front of arm 0 and back: |Lk| rises to about 0.4 and falls
    back to ~0, never ENTANGLED, no event."""
    b = hanging_arm((0.0, 0.0), n=21)
    tips = np.concatenate([np.linspace(-0.1, 0.5, 30), np.linspace(0.5, -0.1, 30)[1:]])
    frames = [np.linspace([-0.1, 0.03, 0.0], [x, 0.03, -0.5], 21) for x in tips]
    lk = [abs(float(features(jnp.asarray(np.stack([b, a]), jnp.float32), 0).lk[0, 1])) for a in frames]
    assert 0.3 < max(lk) < 0.5 and lk[-1] < 0.05
    ent = np.array([status_of([b, a]) == T.ENTANGLED for a in frames])
    assert int(entangle_onsets(ent).sum()) == 0


def test_half_wrap_is_the_boundary_and_a_full_wrap_is_entangled():
    """A coil of t turns around a straight arm has |Lk| ~ 0.98 t: a half wrap (0.49) is WARNING,
    0.6 of a turn and a full wrap (0.98) are ENTANGLED with that pair flagged."""
    b = hanging_arm((0.0, 0.0), n=41)
    assert status_of([b, coiled_arm(turns=0.5)]) == T.WARNING
    assert status_of([b, coiled_arm(turns=0.6)]) == T.ENTANGLED
    f = features(jnp.asarray(np.stack([b, coiled_arm(turns=1.0), hanging_arm((0.5, 0.0), n=41)]), jnp.float32), 0)
    assert int(f.status) == T.ENTANGLED and 0.9 < abs(float(f.lk[0, 1])) < 1.0
    assert bool(f.pairs[0, 1]) and not bool(f.pairs[0, 2]) and not bool(f.pairs[1, 2])


def test_wrap_then_unwind_is_one_event_that_ends():
    """Winding 0 -> 1 -> 0 turns: one event. Without hysteresis ENTANGLED exactly while the wrap
    exceeds about 0.51 turn (|Lk| >= 0.5); with the scenarios' lk_release = 0.4 it starts there
    and ends only once |Lk| < 0.4 on the way back; SAFE again once unwound."""
    b = hanging_arm((0.0, 0.0), n=41)
    turns = np.concatenate([np.linspace(0.0, 1.0, 21), np.linspace(1.0, 0.0, 21)[1:]])
    ent = np.array([status_of([b, coiled_arm(turns=t)]) == T.ENTANGLED for t in turns])
    np.testing.assert_array_equal(ent, 0.983 * turns >= 0.5)
    assert int(entangle_onsets(ent).sum()) == 1
    assert status_of([b, coiled_arm(turns=0.0)]) != T.ENTANGLED
    cfg = T.TopoConfig(lk_release=0.4)
    prev, held = None, []
    for t in turns:
        f = T.topo_features(jnp.asarray(np.stack([b, coiled_arm(turns=t)]), jnp.float32), 0, cfg, prev_pairs=prev)
        prev = f.pairs
        held.append(bool(f.entangled))
    held = np.array(held)
    rising = np.arange(len(turns)) <= 20
    expect = np.where(rising, 0.983 * turns >= 0.5, 0.983 * turns >= 0.4)
    np.testing.assert_array_equal(held, expect)
    assert held.sum() > ent.sum() and int(entangle_onsets(held).sum()) == 1


def test_hysteresis_merges_a_wrap_hovering_at_the_threshold():
    """|Lk| oscillating between 0.45 and 0.55: an event per crossing of 0.5 without hysteresis,
    one event with lk_release = 0.4; dropping below 0.4 releases the pair."""
    lk_seq = [0.3, 0.55, 0.45, 0.55, 0.45, 0.55, 0.35, 0.45]
    plain, held, prev = [], [], None
    cfg = T.TopoConfig(lk_release=0.4)
    for v in lk_seq:
        m = jnp.asarray([[0.0, v], [v, 0.0]], jnp.float32)
        plain.append(bool(T.is_entangled(m, 0, cfg)))
        held.append(bool(T.is_entangled(m, 0, cfg, prev)))
        prev = T.entangled_pairs(m, cfg, prev)
    assert int(entangle_onsets(np.array(plain)).sum()) == 3
    np.testing.assert_array_equal(held, [False, True, True, True, True, True, False, False])
    assert int(entangle_onsets(np.array(held)).sum()) == 1


def _swap(p, i, sign, steps=12):
    """Tips p (3, 3) -> frames swapping the strands at x-positions i, i+1 by a half turn about
    their midpoint: clockwise seen from +z (the left strand passes over, larger y) for
    sign = +1, i.e. sigma_{i+1}^{+1}; counter-clockwise for -1."""
    order = np.argsort(p[:, 0])
    a, b = order[i], order[i + 1]
    mid = 0.5 * (p[a] + p[b])
    out = []
    for th in np.linspace(0.0, np.pi, steps + 1)[1:]:
        q = p.copy()
        for j in (a, b):
            r = p[j] - mid
            c, s = np.cos(-sign * th), np.sin(-sign * th)
            q[j] = mid + np.array([c * r[0] - s * r[1], s * r[0] + c * r[1], r[2]])
        out.append(q)
    return out


def _pair_linking(word, n):
    """Linking number of each strand pair in the closure of a pure braid word: half the signed
    crossings between the two strands (tracked through the permutation)."""
    pos = list(range(n))  # pos[k] = strand at position k
    lk = np.zeros((n, n))
    for letter in word:
        i = abs(letter) - 1
        a, b = pos[i], pos[i + 1]
        lk[a, b] += 0.5 * np.sign(letter)
        lk[b, a] = lk[a, b]
        pos[i], pos[i + 1] = b, a
    return lk


def _weave(k):
    """Mounts (3, 3) and tip frames braiding (sigma_1 sigma_2^-1)^k, the Borromean braid for k = 3."""
    mounts = np.array([[-0.15, 0.0, 0.0], [0.0, 0.0, 0.0], [0.15, 0.0, 0.0]])
    frames = [mounts + np.array([0.0, 0.0, -0.45])]
    for letter in [1, -2] * k:
        frames += _swap(frames[-1], abs(letter) - 1, np.sign(letter))
    return mounts, np.stack(frames)


def test_three_arm_weave_is_not_entangled_and_warns_by_its_length():
    """Three tips braid sigma_1 sigma_2^-1 three times (the Borromean braid: pure, every pair
    unlinked, not trivial). The scanner's word equals it, every pair's linking in the closure is
    0, and with the arms hanging straight again only the |Br| term of TP is left: with the
    scenario's calibrated c1 = 20 and tp_warning = 0.6 six letters are SAFE and the weave warns
    from 14 letters (tanh(14 / 20) >= 0.6). Braid length alone never makes ENTANGLED unless
    ``br_entangled`` is set."""
    from tamarl_jax.envs import make_env

    cfg = make_env("simple").topo_cfg
    mounts, tips = _weave(3)
    word = [1, -2] * 3
    br = T.scan_braid(jnp.asarray(tips, jnp.float32), capacity=64)
    got = T.word(br)
    assert braid_equal(got, word, 3) and not is_trivial(got, 3)
    np.testing.assert_array_equal(np.asarray(br.permutation), [0, 1, 2])
    np.testing.assert_array_equal(_pair_linking(got, 3), np.zeros((3, 3)))
    np.testing.assert_allclose(tips[-1], tips[0], atol=1e-6)
    arms = jnp.asarray(np.stack([np.linspace(m, t, 21) for m, t in zip(mounts, tips[-1])]), jnp.float32)
    f = T.topo_features(arms, int(br.length), cfg)
    assert int(br.length) == 6 and float(np.abs(np.asarray(f.lk)).max()) < 1e-3
    assert int(f.status) == T.SAFE and not bool(f.entangled)
    long = T.scan_braid(jnp.asarray(_weave(7)[1], jnp.float32), capacity=64)
    assert int(long.length) == 14 and not is_trivial(T.word(long), 3)
    assert int(T.topo_features(arms, int(long.length), cfg).status) == T.WARNING
    assert int(T.topo_features(arms, 13, cfg).status) == T.SAFE
    assert int(T.topo_status(f.lk, 6, T.TopoConfig(br_entangled=6))) == T.ENTANGLED


def test_warning_lead_time_and_safe_share_on_hand_made_traces():
    """Lead time = length of the WARNING run right before each event; SAFE share counts only the
    valid steps of event-free episodes."""
    from tamarl_jax.envs.calibrate import lead_times, safe_share

    lk = np.array([[0.1, 0.45, 0.45, 0.45, 0.6, 0.1, 0.2, 0.6, 0.1],
                   [0.1, 0.1, 0.45, 0.1, 0.1, 0.1, 0.1, 0.1, 0.45]])
    tr = {"lk": lk, "br": np.zeros_like(lk), "ent": lk >= 0.5,
          "valid": np.array([[True] * 9, [True] * 8 + [False]])}
    # episode 0: warned for 3 steps before the first event, 0 before the second (0.2 < 0.4)
    np.testing.assert_allclose(lead_times(tr, 0.4, 20.0, 0.05), [0.15, 0.0])
    assert safe_share(tr, 0.4, 20.0) == 7 / 8  # episode 1 only, its last step invalid
    br = dict(tr, br=np.full_like(lk, 10.0))  # tanh(10 / 20) = 0.46 lifts every step to WARNING
    np.testing.assert_allclose(lead_times(br, 0.5, 20.0, 0.05), [0.2, 0.1])
    assert safe_share(br, 0.5, 20.0) == 0.0

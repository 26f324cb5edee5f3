"""Static validation against independent solutions (small sizes; full size in
``python -m tamarl_jax.physics.validate``)."""

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax import physics
from tamarl_jax.physics import validate


def test_large_deflection_cantilever_matches_reissner_bvp():
    r = validate.cantilever_large()  # measured 0.79 % of L at 10 nodes
    assert r["error"] < 0.01, r


def test_stiff_cantilever_matches_timoshenko():
    r = validate.cantilever()  # measured 1.1 % of the deflection at 10 nodes
    assert r["error"] < 0.02, r


def test_validator_prints_a_table_and_writes_json_and_a_figure(tmp_path, capsys):
    """``python -m tamarl_jax.physics.validate``: a row per case with its result, error and bound,
    the JSON with the same numbers, the PNG; an unknown case is refused by name."""
    import json

    import pytest

    assert validate.main(["--cases", "cantilever", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    res = json.loads((tmp_path / "validation.json").read_text())
    r = res["cantilever"]
    assert r["pass"] is True and r["error"] <= r["bound"] and res["_meta"]["dtype"] == "float32"
    row = next(line for line in out.splitlines() if line.startswith("cantilever "))
    assert row.split()[:4] == ["cantilever", "PASS", f"{r['error']:.4g}", f"{r['bound']:.3g}"]
    assert "error" in out.splitlines()[1] and "bound" in out.splitlines()[1]
    assert (tmp_path / "validation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        validate.main(["--cases", "cantilevr", "--out", str(tmp_path)])
    assert "--cases: unknown case(s) ['cantilevr']; known: " in capsys.readouterr().err


def test_cantilever_float64():
    with jax.enable_x64(True):
        r = validate.cantilever(dtype=jnp.float64)
    assert r["error"] < 0.02, r
    assert r["residual_speed"] < 1e-4


def test_refinement_is_second_order():
    r = validate.refinement(sizes=(5, 9, 17))  # 4, 8, 16 elements: observed orders about 2.0
    assert min(r["observed_orders"]) > 1.8, r


def test_constant_curvature_command_gives_arc():
    r = validate.arc(a=0.7)
    assert r["error"] < 0.01, r


def test_twist_command_gives_commanded_twist():
    r = validate.twist(a=0.8)
    assert r["error"] < 0.015, r
    assert r["tip_offset_m"] < 1e-3  # pure twist does not bend a straight rod


def test_static_shape_is_an_equilibrium_of_step():
    p = physics.RodParams(n_arms=1)
    base = physics.hanging_bases(jnp.zeros((1, 3)))
    cmd = jnp.zeros(p.action_size).at[0::4].set(0.6).at[3].set(0.5)
    x = physics.static_shape(p, cmd, physics.BasePose(base.position[0], base.rotation[0]))
    rest = physics.action_to_command(p, cmd[None])
    state = physics.init_state(p, base)
    state = state.replace(rest=rest, command=rest)
    ws = physics.Workspace(lo=-jnp.ones(3) * 5, hi=jnp.ones(3) * 5)
    run = jax.jit(lambda s: jax.lax.scan(
        lambda c, _: (physics.step(p, c, cmd[None], physics.Obstacles.empty(1), ws)[0], None), s, None, length=140)[0])
    state = run(state)
    assert np.max(np.abs(np.asarray(state.x[0]) - np.asarray(x))) < 1e-3
    assert float(jnp.max(jnp.abs(state.x[0] - base.position[0]))) > 0.1


def test_static_shape_matches_pyelastica():
    r = validate.pyelastica(n_nodes=10, t_end=1.5)
    assert r["error"] is not None
    assert r["bound"] == 0.01 and r["error"] < r["bound"], r  # measured 0.28 % of L (1.5 s)

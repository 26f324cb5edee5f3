"""The printed evaluation summary and the metric documentation: every key that an evaluation
reports has a label, a unit and a line in docs/metrics.md; the table shows the right numbers."""

import os

import numpy as np

from tamarl_jax.train.evaluate import EVAL_KEYS, summarize, term_weights
from tamarl_jax.train.report import SUMMARY_KEYS, describe, summary_lines

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "metrics.md")


class _Env:  # term_weights reads env.cfg.reward
    class cfg:
        class reward:
            local = process_bonus = precision = safety = collab = topo_local = 1.0


def _per_seed(seeds=2, layouts=3, seed=0):
    rng = np.random.default_rng(seed)
    m = {k: rng.uniform(0, 1, (seeds, layouts)) for k in EVAL_KEYS}
    m.update({f"reward_{k}": rng.normal(size=(seeds, layouts)) for k in term_weights(_Env)})
    # the safety layer's sums: arm-steps moved of 2 arms x 50 steps, correction norms
    m["safety_agent_steps"] = np.full((seeds, layouts), 100.0)
    m["safety_moved"] = rng.integers(0, 101, (seeds, layouts)).astype(float)
    m["safety_correction"] = rng.uniform(0, 30, (seeds, layouts))
    m["safety_qp_fallbacks"] = rng.integers(0, 3, (seeds, layouts)).astype(float)
    m["safety_backup"] = rng.integers(0, 101, (seeds, layouts)).astype(float)
    return m


def test_intervention_rate_is_the_share_of_arm_steps_moved():
    per = _per_seed()
    per["safety_moved"] = np.array([[10.0, 30.0, 50.0], [0.0, 0.0, 100.0]])
    per["safety_agent_steps"] = np.array([[100.0, 100.0, 100.0], [200.0, 100.0, 100.0]])
    per["safety_backup"] = np.array([[0.0, 20.0, 40.0], [50.0, 0.0, 0.0]])
    s = summarize(per)
    np.testing.assert_allclose(s["intervention_rate"], [30.0, 100 / 3])
    np.testing.assert_allclose(s["backup_rate"], [20.0, 25 / 3])
    np.testing.assert_allclose(s["safety_correction"], (per["safety_correction"] / per["safety_agent_steps"]).mean(1))
    plain = {k: v for k, v in _per_seed().items() if not k.startswith("safety_")}
    assert "intervention_rate" not in summarize(plain)  # no layer, no figure


def test_every_reported_metric_is_described_and_documented():
    keys = summarize(_per_seed())
    doc = open(DOCS).read()
    for k in keys:
        assert describe(k)
        assert f"`{k}`" in doc, f"{k} is not in docs/metrics.md"
    from tamarl_jax.algos import registry

    for k in {k for name in registry.names() for k in registry.log_keys(name)}:
        assert f"`{k}`" in doc, f"training metric {k} is not in docs/metrics.md"


def test_summary_table_shows_means_and_stds_over_seeds_in_percent():
    per = _per_seed()
    per["completion_rate"] = np.array([[0.5, 0.5, 1.0], [0.0, 0.25, 0.5]])  # seeds: 66.67 %, 25 %
    summ = summarize(per)
    sto = summarize(_per_seed(seed=1))
    lines = summary_lines({**summ, **{f"stochastic_{k}": v for k, v in sto.items()}}, "header")
    assert lines[0] == "header" and "deterministic" in lines[1] and "stochastic" in lines[1]
    row = next(r for r in lines if r.strip().startswith("completion"))
    mean, std = np.mean([200 / 3, 25.0]), np.std([200 / 3, 25.0])
    assert row.split()[1:5] == [f"{mean:.1f}", "+-", f"{std:.1f}", "%"]
    assert len(lines) == 2 + len(SUMMARY_KEYS)
    assert any(r.strip().startswith("reward trained on") for r in lines)  # train and eval rewards differ here


def test_training_reward_row_is_dropped_when_it_is_the_full_reward():
    summ = summarize(_per_seed())
    summ["train_reward"] = list(summ["eval_reward"])
    lines = summary_lines(summ, "h")
    assert not any("reward trained on" in r for r in lines) and "stochastic" not in lines[1]
    assert any(r.strip().startswith("reward (eq. 26, full)") for r in lines)


def test_progress_bar_shows_updates_rate_and_time_left_and_keeps_log_lines(capsys):
    from tamarl_jax.train.progress import Progress, fmt_s

    lines = []
    p = Progress(lambda s: (lines.append(s), print(s)), total=4, initial=1, bar=True)
    p.advance(2, 1234.0, 125.0)
    p.line("update 3/4")
    p.close()
    out = capsys.readouterr().out
    assert "3/4 updates" in out and "1,234 env steps/s" in out and "training left 2m05s" in out
    assert lines == ["update 3/4"] and "update 3/4\n" in out
    quiet = Progress(lines.append, total=4, bar=False)
    quiet.advance(4, 1.0, 1.0)
    quiet.line("x")
    assert capsys.readouterr().out == "" and lines[-1] == "x"
    assert [fmt_s(s) for s in (12.4, 245, 3720)] == ["12s", "4m05s", "1h02m"]

"""Names, units and meanings of the evaluation metrics (the keys of ``evaluate.summarize``), and
the labelled summary table that ``tamarl train`` and ``tamarl eval`` print. docs/metrics.md
documents the same keys."""

from __future__ import annotations

import numpy as np

# key -> (label, unit, meaning). Every value is per evaluation episode of one seed, then averaged
# over the evaluation layouts; the printed figure is the mean (+- std) over seeds.
METRICS = {
    "completion_rate": ("completion", "%", "share of the task DAG's processes finished by the end of the episode"),
    "entanglement_rate": ("entanglement", "%", "share of episodes with at least one entangled step "
                          "(some arm pair with |Lk| >= lk_entangled)"),
    "entangle_events": ("entanglement events", "/episode", "times per episode a pair became entangled "
                        "after a step without entanglement"),
    "idle_rate": ("idle", "%", "share of arm-steps in which an arm had no process while a ready process "
                  "was unassigned"),
    "eval_reward": ("reward (eq. 26, full)", "/episode", "episode return of the full arm reward, "
                    "topology terms included, mean over arms"),
    "train_reward": ("reward trained on", "/episode", "episode return of the reward the algorithm optimises, "
                     "mean over arms: equal to eval_reward for TA-MAPPO, without the topology terms for MAPPO"),
    "c1_violations": ("C1 clearance violations", "/episode", "(node, obstacle) pairs closer than the clearance "
                      "plus nodes outside the workspace, summed over control steps"),
    "c2_limited": ("C2 speed-limited", "/episode", "node-substeps whose speed was limited to v_max, summed "
                   "over control steps"),
    "c3_violations": ("C3 shape violations", "/episode", "curvature, torsion and arc-length limit violations "
                      "(node counts), summed over control steps"),
    "intervention_rate": ("safety intervention", "%", "share of arm-steps whose action the safety layer moved by "
                          "more than its epsilon (in monitor mode: would have moved)"),
    "safety_correction": ("safety correction", "/arm-step", "mean Euclidean norm of the safety layer's change "
                          "of an arm's action per arm-step (action units)"),
    "safety_qp_fallbacks": ("safety QP fallbacks", "/episode", "steps per episode on which the safety layer's QP "
                            "failed and the one-constraint projection was executed instead"),
    "backup_rate": ("safety backup", "%", "share of arm-steps on which the safety layer's backup stage retracted "
                    "the arm (in monitor mode: would have)"),
    "nan_rate": ("non-finite episodes", "%", "share of episodes in which the physics produced a NaN or inf"),
}
TERMS = {
    "reward_local": "local progress term (approach toward the assigned target, plus 1 per schedule step of work)",
    "reward_process_bonus": "bonus of 1 for finishing a process",
    "reward_precision": "precision term exp(-(d / tol)^2) of an assigned arm",
    "reward_safety": "safety penalty (share of nodes violating C1 or the workspace, or over v_max)",
    "reward_collab": "collaboration term (processes the team completes, per arm)",
    "reward_topo_local": "local topology penalty (|Lk| beyond the dead zone, membership of an entangled pair)",
}
LABEL_WIDTH = 34  # of the first column of the summary table
SUMMARY_KEYS = ("completion_rate", "entanglement_rate", "idle_rate", "eval_reward", "train_reward",
                "c1_violations", "c2_limited", "c3_violations", "intervention_rate", "backup_rate", "nan_rate")


def describe(key: str) -> str:
    """One-line meaning of a summary key, with its unit."""
    if key in METRICS:
        label, unit, meaning = METRICS[key]
        return f"{label} [{unit}]: {meaning}"
    if key in TERMS:
        return f"{key} [/episode]: signed, weighted contribution of the {TERMS[key]} to eval_reward"
    raise KeyError(key)


def _cell(values, unit: str) -> str:
    v = np.asarray(values, float)
    f = ".1f" if unit == "%" else ".2f" if unit == "/episode" else ".3f"
    s = f"{v.mean():{f}}"
    if v.size > 1:
        s += f" +- {v.std():{f}}"
    return s + (" %" if unit == "%" else "")


def summary_lines(summ: dict, header: str) -> list[str]:
    """A labelled table of the main metrics of one evaluation (``summ`` as from ``run_eval``:
    deterministic keys, and ``stochastic_<key>`` when the stochastic policy was evaluated):
    mean +- std over seeds. The row of the training reward is left out where it equals the full
    reward. The full set, reward terms included, is in the results JSON."""
    sto = any(k.startswith("stochastic_") for k in summ)
    lines = [header, f"  {'':{LABEL_WIDTH}s}{'deterministic':>18s}" + (f"{'stochastic':>18s}" if sto else "")]
    for k in SUMMARY_KEYS:
        if k not in summ:
            continue
        if k == "train_reward" and "eval_reward" in summ and np.allclose(summ[k], summ["eval_reward"]):
            continue  # the algorithm trained on the full reward (TA-MAPPO)
        label, unit, _ = METRICS[k]
        row = f"  {label + ('' if unit == '%' else ' ' + unit):{LABEL_WIDTH}s}{_cell(summ[k], unit):>18s}"
        if sto:
            row += f"{_cell(summ['stochastic_' + k], unit):>18s}"
        lines.append(row)
    return lines

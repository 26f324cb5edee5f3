"""The training driver: jitted, seed-vmapped chunks of updates in a Python loop that logs,
evaluates and checkpoints between chunks, so a resumed run replays exactly the same program."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Callable

import jax
import numpy as np

from tamarl_jax.algos.mappo import SAFETY_KEYS, SCHEDULER_EPISODE_KEYS, MAPPOConfig, Trainer
from tamarl_jax.algos.off_policy import METRIC_KEYS as OFF_POLICY_KEYS
from tamarl_jax.algos.registry import make_train
from tamarl_jax.algos.scheduler import METRIC_KEYS as SCHED_METRIC_KEYS
from tamarl_jax.train import checkpoint as ckpt
from tamarl_jax.train import sharding as shd
from tamarl_jax.train import plots
from tamarl_jax.train.progress import Progress, fmt_s
from tamarl_jax.train.report import summary_lines
from tamarl_jax.train.config import RunConfig, TrainConfigError, from_dict, to_dict
from tamarl_jax.safety import SafetyConfig
from tamarl_jax.train.evaluate import evaluate_scripted, make_evaluator, summarize, unstack

LOG_KEYS = ("update", "env_steps", "episodes", "episode_return", "episode_return_eval", "completion_rate",
            "episode_entangled", "idle_rate", "step_reward", "loss", "pg_loss", "value_loss", "entropy", "approx_kl",
            "clip_frac", "grad_norm", "log_std", "nonfinite_steps", "reset_pool_reused", "risk_head_loss")
# HAPPO / HATRPO's own metrics (algos.happo): the critic's loss, the mean M-factor and ratio, and
# HATRPO's line-search outcome
TRUST_REGION_KEYS = ("critic_loss", "factor_mean", "ratio_mean", "accepted", "kl", "surrogate_gain", "step_fraction")
# the learned scheduler's update and episode metrics (algos.scheduler)
SCHEDULER_KEYS = SCHED_METRIC_KEYS + SCHEDULER_EPISODE_KEYS


@dataclasses.dataclass
class Built:
    """Compiled-once functions of one config: init over a (S, 2) key batch (``lax.map`` over
    seeds, which compiled a little faster than ``vmap`` on the medium scenario) and chunks of n
    updates over a seed-batched state (``chunk(n)``, vmapped over seeds, cached per n and
    placement). With ``shardings`` (``train.sharding``: the state's placement on a device mesh)
    init creates the state in that placement and the chunk is compiled for it."""

    trainer: Trainer
    init: Callable
    chunks: dict
    inits: dict = dataclasses.field(default_factory=dict)

    def shardings(self, keys: jax.Array, devices: int = 1):
        """The state's placement on a mesh of ``devices`` devices (env batch split, rest replicated)."""
        n_envs = self.trainer.config.num_envs
        return shd.state_shardings(jax.eval_shape(self.init, keys), shd.make_mesh(devices, n_envs), n_envs)

    def init_on(self, shardings) -> Callable:
        k = _placement(shardings)
        if k not in self.inits:
            tr = self.trainer
            self.inits[k] = jax.jit(lambda keys: jax.lax.map(tr.init, keys), out_shardings=shardings)
        return self.inits[k]

    def chunk(self, n: int, shardings=None) -> Callable:
        k = (n, _placement(shardings))
        if k not in self.chunks:
            f = jax.vmap(lambda ts: self.trainer.train_chunk(ts, n))
            if shardings is None:
                self.chunks[k] = jax.jit(f)
            else:
                rep = shd.replicated(jax.tree.leaves(shardings)[0].mesh)
                self.chunks[k] = jax.jit(f, in_shardings=(shardings,), out_shardings=(shardings, rep))
        return self.chunks[k]

    def compiled(self, n: int, shardings=None) -> bool:
        return (n, _placement(shardings)) in self.chunks


def _placement(shardings):
    """Hashable identity of a state placement (None: unplaced)."""
    return None if shardings is None else tuple(jax.tree.leaves(shardings))


_BUILT: dict[str, Built] = {}
_EVALUATORS: dict[tuple, Callable] = {}


def _key(mcfg: MAPPOConfig) -> str:
    """Identity of the compiled program: every field except num_updates (chunks do not use it)."""
    d = dataclasses.asdict(mcfg)
    d.pop("num_updates")
    return json.dumps(d, sort_keys=True, default=str)


def build(mcfg: MAPPOConfig) -> Built:
    """The (cached) Built of ``mcfg``: equal configs share compiled programs in one process."""
    k = _key(mcfg)
    if k not in _BUILT:
        tr = make_train(mcfg)
        _BUILT[k] = Built(trainer=tr, init=jax.jit(lambda keys: jax.lax.map(tr.init, keys)), chunks={})
    return _BUILT[k]


def _eval_key(mcfg: MAPPOConfig, n_episodes: int, seed: int) -> tuple:
    return (_key(mcfg), n_episodes, seed)


def evaluator(mcfg: MAPPOConfig, n_episodes: int, seed: int) -> Callable:
    """The compiled-once evaluation of ``mcfg`` (``evaluate.make_evaluator``)."""
    k = _eval_key(mcfg, n_episodes, seed)
    if k not in _EVALUATORS:
        _EVALUATORS[k] = make_evaluator(build(mcfg).trainer, n_episodes, seed)
    return _EVALUATORS[k]


def host(tree):
    """Host copies (NumPy) of replicated arrays, from this process's first shard (a multi-host
    array is not fully addressable, but each process holds a whole replica)."""
    return jax.tree.map(lambda x: np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else x, tree)


def seed_keys(rcfg: RunConfig) -> jax.Array:
    base = jax.random.PRNGKey(rcfg.seed)
    return jax.numpy.stack([jax.random.fold_in(base, i) for i in range(rcfg.seeds)])


def _rows(metrics: dict) -> list[dict]:
    keys = tuple(k for k in LOG_KEYS + TRUST_REGION_KEYS + SCHEDULER_KEYS + OFF_POLICY_KEYS + SAFETY_KEYS
                 if k in metrics)  # the algorithm's own
    m = {k: np.asarray(metrics[k]) for k in keys}
    s, n = m["update"].shape
    rows = []
    for j in range(n):
        for i in range(s):
            r = {"update": int(m["update"][i, j]), "seed": i}
            r.update({k: float(m[k][i, j]) for k in keys if k != "update"})
            rows.append(r)
    return rows


def _nanmean(xs) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return float(np.mean(xs)) if xs else float("nan")


def run_eval(mcfg: MAPPOConfig, params_b, n_episodes: int, seed: int):
    """(summary over seeds, stacked states of seed 0's deterministic policy on layout 0: the
    GIF's episode) of one evaluation: the deterministic policy's metrics, and the stochastic
    policy's with the prefix ``stochastic_``. It runs on one device (``sharding.on_one_device``)."""
    det, sto, traj = evaluator(mcfg, n_episodes, seed)(shd.on_one_device(params_b))
    summ = summarize(host(det))
    summ.update({f"stochastic_{k}": v for k, v in summarize(host(sto)).items()})
    return summ, traj


OUTPUTS = ("metrics.csv", "evals.csv", "results.json", "reward_curve.png", "rollout.gif")


class RunExistsError(TrainConfigError):
    """The output directory already holds a run and neither resume nor force was given."""


def _claim_output(out: str, ck_dir: str, resume: bool, force: bool) -> None:
    """Refuse to start a fresh run over an existing one unless ``force`` (which then removes the
    old checkpoints, event files and output files; other files in ``out`` are kept)."""
    if resume:
        return
    step = ckpt.latest_step(ck_dir)
    found = [f for f in OUTPUTS if os.path.exists(os.path.join(out, f))]
    if step is None and not found:
        return
    what = f"checkpoints up to update {step}" if step is not None else ", ".join(found)
    if not force:
        raise RunExistsError(f"{out} already holds a run ({what}); pass --resume to continue it, --force to "
                             f"replace it, or choose another --out")
    import shutil

    for d in (ck_dir, os.path.join(out, "tensorboard")):
        shutil.rmtree(d, ignore_errors=True)
    for f in found:
        os.remove(os.path.join(out, f))


def _eval_rows(e: dict) -> list[dict]:
    """evals.csv rows of one evaluation: one per seed, every metric a number."""
    n = len(next(v for v in e.values() if isinstance(v, list)))
    return [{**{k: v for k, v in e.items() if not isinstance(v, list)}, "seed": i,
             **{k: v[i] for k, v in e.items() if isinstance(v, list)}} for i in range(n)]


def run_training(mcfg: MAPPOConfig, rcfg: RunConfig, out: str, resume: bool = False, force: bool = False,
                 log: Callable[[str], None] = print, clock: Callable[[], float] = time.perf_counter,
                 progress_bar: bool = False) -> dict:
    """Train ``rcfg.seeds`` seeds of ``mcfg`` into ``out`` (checkpoints/, metrics.csv,
    evals.csv, results.json, reward_curve.png, rollout.gif, tensorboard/ with
    ``rcfg.tensorboard``); with ``resume`` continue from the latest checkpoint in ``out``
    (num_updates may differ from the checkpointed run's, to extend it; every other algorithm
    field and the seeds must match). A fresh run into a directory that already holds one is
    refused (``RunExistsError``) unless ``force``. Returns the results.json payload. ``clock``
    (seconds) measures wall time and the ``rcfg.max_wall_s`` budget; ``progress_bar`` draws a
    tqdm bar over updates (for terminals) besides the ``log`` lines."""
    t_call = clock()
    if rcfg.devices == "auto":
        shd.request_host_devices()  # before anything starts JAX's backends
    main = shd.is_main_process()  # process 0 logs and writes the files; all take part in checkpoints
    if not main:
        log, progress_bar = (lambda _: None), False
    ck_dir = os.path.join(out, "checkpoints")
    if main:
        _claim_output(out, ck_dir, resume, force)
        os.makedirs(out, exist_ok=True)
    cfg_dict = to_dict(mcfg, rcfg)
    history, evals, wall_before = [], [], 0.0
    step = ckpt.latest_step(ck_dir) if resume else None
    if resume and step is None:
        log(f"--resume: no checkpoint in {ck_dir}; starting fresh")
    if step is not None:  # a checkpoint of another config is refused before anything is built
        meta = ckpt.restore_meta(ck_dir, step)
        saved_m, saved_r = from_dict(meta["config"])
        if _key(saved_m) != _key(mcfg) or saved_r.seeds != rcfg.seeds or saved_r.seed != rcfg.seed:
            raise TrainConfigError(f"--resume: the checkpoint in {ck_dir} was made with a different config "
                                   f"(algo/env/mappo other than num_updates, or seeds); use a fresh --out")
    b = build(mcfg)
    keys = seed_keys(rcfg)
    # "auto" splits MAPPO / TA-MAPPO (the sharded path the tests cover); the others run on one device
    auto_ok = getattr(mcfg, "algo", None) in ("mappo", "ta_mappo")
    n_dev = shd.resolve_devices(rcfg.devices if rcfg.devices != "auto" or auto_ok else 1, mcfg.num_envs)
    shardings = b.shardings(keys, n_dev)
    if step is not None:
        state, meta, step = ckpt.restore(ck_dir, jax.eval_shape(b.init, keys), step, shardings)
        history, evals, wall_before = meta["history"], meta["evals"], meta["wall_s"]
        log(f"resumed from update {step}")
    else:
        log(f"initialising {rcfg.seeds} seeds x {mcfg.num_envs} environments of {mcfg.scenario} "
            f"(the first call compiles the resets) ...")
        state = b.init_on(shardings)(keys)
    tb = None
    if rcfg.tensorboard and main:
        from tamarl_jax.train.tblog import TensorBoardLog

        tb = TensorBoardLog(os.path.join(out, "tensorboard"))
    mgr = ckpt.manager(ck_dir, rcfg.keep_checkpoints)
    total = mcfg.num_updates
    done_updates = int(host(state.update)[0])
    steps_per_update = mcfg.env_steps_per_update
    t0 = clock()
    repeat = getattr(mcfg, "action_repeat", 1)
    held = f" (actions held {repeat} control steps)" if repeat > 1 else ""
    log(f"training {mcfg.algo} on {mcfg.scenario}: {rcfg.seeds} seeds x {mcfg.num_envs} envs x {mcfg.rollout_len} "
        f"steps{held}, {total} updates, env batch split over {n_dev} of {len(jax.devices())} {jax.devices()[0].platform} "
        f"device(s)")
    bar = Progress(log, total, done_updates, bar=progress_bar)
    stopped, first, evaluated_at = None, None, None
    while done_updates < total:
        if rcfg.max_wall_s and clock() - t_call >= rcfg.max_wall_s:
            stopped = f"time budget run.max_wall_s = {rcfg.max_wall_s:g} s reached after update {done_updates}"
            bar.line(f"stopping: {stopped}")
            break
        n = min(rcfg.chunk_updates, total - done_updates)
        if not b.compiled(n, shardings):
            bar.line(f"compiling the training program ({n} updates per chunk; the first chunk's time includes it) ...")
        t_chunk = clock()
        state, metrics = b.chunk(n, shardings)(state)
        rows = _rows(host(metrics))
        history.extend(rows)
        if tb is not None:
            tb.updates(rows)
        done_updates = int(host(state.update)[0])
        last = [r for r in rows if r["update"] == done_updates]
        wall = wall_before + clock() - t0
        ret = _nanmean(r["episode_return"] for r in rows)
        episodes = (f"return {ret:.3f}  completion {100 * _nanmean(r['completion_rate'] for r in rows):.1f}%  "
                    f"entangled {100 * _nanmean(r['episode_entangled'] for r in rows):.1f}%"
                    if not math.isnan(ret) else "no training episode ended in this chunk")
        if first is None:
            first = (clock(), done_updates)  # the first chunk's time includes the compile
            eta, rate, left = "", None, None
        else:
            per_update = (clock() - first[0]) / (done_updates - first[1])
            left = per_update * (total - done_updates)
            if rcfg.max_wall_s:
                left = min(left, max(rcfg.max_wall_s - (clock() - t_call), 0.0))
            rate = n * steps_per_update / max(clock() - t_chunk, 1e-9)
            eta = f"  {rate:,.0f} env steps/s per seed  training left {fmt_s(left)}"
        bar.advance(n, rate, left)
        bar.line(f"update {done_updates}/{total}  env steps/seed {int(last[0]['env_steps'])}  wall {wall:.1f}s{eta}  "
                 f"{episodes}")
        if rcfg.eval_every and done_updates % rcfg.eval_every == 0 and done_updates < total:
            bar.line(_eval_notice(mcfg, rcfg.eval_episodes, rcfg.eval_seed, rcfg.seeds))
            summ, traj = run_eval(mcfg, state.params, rcfg.eval_episodes, rcfg.eval_seed)
            evals.append({"update": done_updates, "env_steps": int(last[0]["env_steps"]), **summ})
            evaluated_at = done_updates
            if tb is not None:
                tb.evaluation(int(last[0]["env_steps"]), summ)
            bar.line(f"  eval: reward {np.mean(summ['eval_reward']):.3f}  completion {np.mean(summ['completion_rate']):.1f}%  "
                     f"entanglement {np.mean(summ['entanglement_rate']):.1f}%  idle {np.mean(summ['idle_rate']):.1f}%  "
                     f"(stochastic: completion {np.mean(summ['stochastic_completion_rate']):.1f}%  "
                     f"entanglement {np.mean(summ['stochastic_entanglement_rate']):.1f}%)")
        ckpt.save(mgr, done_updates, state, {"config": cfg_dict, "update": done_updates, "history": history,
                                             "evals": evals, "wall_s": wall})
    bar.close()
    train_wall = wall_before + clock() - t0
    # an evaluation of these parameters made by this call with these settings (the budget stopped
    # the run right after a scheduled one) is the final one: evaluation is deterministic in the
    # parameters, so running it again would only repeat it
    prior = evals[-1] if evaluated_at == done_updates else None
    if prior is None:
        log(_eval_notice(mcfg, rcfg.eval_episodes, rcfg.eval_seed, rcfg.seeds, final=True))
        summ, traj = run_eval(mcfg, state.params, rcfg.eval_episodes, rcfg.eval_seed)
    else:  # ``traj`` is that evaluation's
        log(f"final evaluation: the evaluation after update {done_updates} (the same parameters)")
        summ = {k: v for k, v in prior.items() if k not in ("update", "env_steps")}
    env_steps = int(host(state.env_steps)[0])
    evals = [e for e in evals if e["update"] != done_updates]
    evals.append({"update": done_updates, "env_steps": env_steps, **summ})
    if tb is not None:
        tb.evaluation(env_steps, summ)
        tb.close()
    for line in summary_lines(summ, f"final evaluation after {done_updates} updates ({env_steps:,} env steps per seed): "
                                    f"{rcfg.eval_episodes} layouts (seed {rcfg.eval_seed}) x {rcfg.seeds} seeds, "
                                    f"mean +- std over seeds"):
        log(line)
    files = ["metrics.csv", "evals.csv", "results.json", "reward_curve.png", "checkpoints/"]
    files += ["rollout.gif"] if rcfg.gif else []
    files += ["tensorboard/"] if tb is not None else []
    results = {"config": cfg_dict, "updates": done_updates, "updates_planned": total, "stopped_early": stopped,
               "env_steps_per_seed": env_steps,
               "train_wall_s": train_wall, "devices": [str(d) for d in jax.devices()[:n_dev]],
               "processes": jax.process_count(), "jax": jax.__version__,
               "final_eval": {k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "per_seed": v}
                              for k, v in summ.items()},
               "evals": evals, "files": files}
    if main:
        plots.write_csv(os.path.join(out, "metrics.csv"), history)
        plots.write_csv(os.path.join(out, "evals.csv"), [r for e in evals for r in _eval_rows(e)])
        plots.reward_curve(os.path.join(out, "reward_curve.png"), history,
                           title=f"{mcfg.algo} / {mcfg.scenario}: training episode return")
        if rcfg.gif:
            from tamarl_jax.envs.render import save_rollout

            log("rendering rollout.gif (seed 0, evaluation layout 0, deterministic policy) ...")
            save_rollout(b.trainer.env, unstack(host(traj)), os.path.join(out, "rollout.gif"), frames=rcfg.gif_frames)
        plots.write_json(os.path.join(out, "results.json"), results)
        log(f"wrote {', '.join(files)} to {out}")
    return results


def _eval_notice(mcfg: MAPPOConfig, episodes: int, seed: int, seeds: int, final: bool = False) -> str:
    """The line printed before an evaluation (which compiles on its first call)."""
    first = _eval_key(mcfg, episodes, seed) not in _EVALUATORS
    return (f"{'final ' if final else ''}evaluation: {episodes} layouts (seed {seed}) x {seeds} seeds, deterministic and "
            f"stochastic policy{', compiling' if first else ''} ...")


def evaluate_baseline(policy: str, scenario: str, episodes: int, seed: int,
                      log: Callable[[str], None] = print, safety: str | SafetyConfig = "off") -> dict:
    """Evaluate a scripted baseline (``envs.scripted.BASELINES``) on ``episodes`` evaluation
    layouts of ``scenario`` (seed ``seed``), its actions through the safety layer ``safety`` (a
    mode name with the default layer settings, or a ``SafetyConfig``); the same metrics as a
    checkpoint evaluation."""
    from tamarl_jax.envs.scripted import make_baseline

    scfg = SafetyConfig(mode=safety) if isinstance(safety, str) else safety
    env, pol = make_baseline(policy, scenario)
    log(f"evaluating {policy} on {scenario}: {episodes} layouts (seed {seed}), safety layer {_layer_words(scfg)}, "
        "compiling ...")
    t = time.perf_counter()
    summ = summarize(evaluate_scripted(env, pol, episodes, seed, scfg))
    for line in summary_lines(summ, f"{policy} on {scenario} ({time.perf_counter() - t:.0f} s):"):
        log(line)
    return {"policy": policy, "scenario": scenario, "episodes": episodes, "eval_seed": seed, "safety": dataclasses.asdict(scfg),
            **summ}


def checkpoint_location(path: str, step: int | None = None) -> tuple[str, int]:
    """(checkpoints folder, step) named by a run directory, its ``checkpoints/`` folder or one
    step folder (``checkpoints/80``), and ``step`` (default: the step folder's, else the latest).
    Raises FileNotFoundError naming what was looked for and the steps that exist."""
    p = os.path.normpath(path)
    if not os.path.isdir(p):
        raise FileNotFoundError(f"no such directory: {path}")
    base, parent = os.path.basename(p), os.path.dirname(p)
    if base.isdigit() and ckpt.latest_step(parent) is not None:
        ck_dir, named = parent, int(base)
        if step is not None and step != named:
            raise FileNotFoundError(f"{path} is the checkpoint of update {named}, but --step {step} was given")
        step = named
    elif base == "checkpoints":
        ck_dir = p
    else:
        ck_dir = os.path.join(p, "checkpoints")
    steps = ckpt.all_steps(ck_dir)
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {ck_dir} (give a run directory written by tamarl train, its "
                                f"checkpoints/ folder or one of its step folders)")
    if step is None:
        step = steps[-1]
    if step not in steps:
        raise FileNotFoundError(f"no checkpoint of update {step} in {ck_dir}; it holds updates {steps}")
    return ck_dir, step


def restore_run(directory: str, step: int | None = None):
    """(checkpoint folder, update, algorithm config, run config, ``Built``, the train state of all
    seeds restored onto one device) of one checkpoint of a run (see ``checkpoint_location`` for the path
    forms; default the latest)."""
    ck_dir, step = checkpoint_location(directory, step)
    mcfg, rcfg = from_dict(ckpt.restore_meta(ck_dir, step)["config"])
    b = build(mcfg)
    keys = seed_keys(rcfg)
    state, _, step = ckpt.restore(ck_dir, jax.eval_shape(b.init, keys), step, b.shardings(keys, 1))
    return ck_dir, step, mcfg, rcfg, b, state


def evaluate_checkpoint(directory: str, episodes: int | None = None, seed: int | None = None,
                        log: Callable[[str], None] = print, step: int | None = None,
                        safety: dict | None = None) -> dict:
    """Evaluate one checkpoint of a run (see ``checkpoint_location`` for the path forms; default
    the latest) on ``episodes`` layouts of seed ``seed`` (default: the run's), through the run's
    safety layer or, where ``safety`` gives fields of ``SafetyConfig`` (e.g. ``{"mode":
    "active", "constraint": "none", "backup_tau": 0.45}``), the run's layer with those fields
    replaced: a policy trained without the layer evaluated behind it. The result records the
    layer evaluated (``safety``)."""
    ck_dir, step, mcfg, rcfg, _, state = restore_run(directory, step)
    if safety:
        mcfg = dataclasses.replace(mcfg, safety=dataclasses.replace(mcfg.safety, **safety))
    n = episodes or rcfg.eval_episodes
    s = rcfg.eval_seed if seed is None else seed
    layer = mcfg.safety.for_evaluation()
    log(f"checkpoint of update {step} in {ck_dir}; safety layer {_layer_words(layer)}; "
        + _eval_notice(mcfg, n, s, rcfg.seeds))
    t = time.perf_counter()
    summ, _ = run_eval(mcfg, state.params, n, s)
    for line in summary_lines(summ, f"{mcfg.algo} on {mcfg.scenario}, update {step} ({time.perf_counter() - t:.0f} s): "
                                    f"{n} layouts (seed {s}) x {rcfg.seeds} seeds, mean +- std over seeds"):
        log(line)
    return {"update": step, "episodes": n, "eval_seed": s, "safety": dataclasses.asdict(layer), **summ}


def _layer_words(layer: SafetyConfig) -> str:
    """The safety layer of an evaluation in a few words (mode, constraint, backup bound)."""
    if not layer.enabled:
        return "off"
    backup = "no backup stage" if layer.backup_tau is None else f"backup at {layer.backup_tau:g}"
    return f"{layer.mode}, constraint {layer.constraint}, {backup}"

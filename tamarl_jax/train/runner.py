"""The training driver: jitted, seed-vmapped chunks of updates in a Python loop, with callbacks
between chunks that log, evaluate, checkpoint and write the outputs (``train.callbacks``), so a
resumed run replays exactly the same program."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Callable

import jax
import numpy as np

from tamarl_jax.algos import registry
from tamarl_jax.algos.rollout import SAFETY_KEYS, SCHEDULER_EPISODE_KEYS
from tamarl_jax.algos.scheduler import METRIC_KEYS as SCHED_METRIC_KEYS
from tamarl_jax.safety import SafetyConfig
from tamarl_jax.train import callbacks as cb
from tamarl_jax.train import checkpoint as ckpt
from tamarl_jax.train import sharding as shd
from tamarl_jax.train.config import RunConfig, TrainConfigError, from_dict, to_dict
from tamarl_jax.train.evaluate import evaluate_scripted, summarize
from tamarl_jax.train.programs import PROGRAMS, Built, Programs, config_key, host, run_eval
from tamarl_jax.train.report import summary_lines

# the learned scheduler's update and episode metrics (algos.scheduler)
SCHEDULER_KEYS = SCHED_METRIC_KEYS + SCHEDULER_EPISODE_KEYS
__all__ = ["Built", "Programs", "build", "evaluator", "run_training", "evaluate_checkpoint", "evaluate_baseline",
           "restore_run", "seed_keys", "host"]


def build(mcfg, programs: Programs = PROGRAMS) -> Built:
    """The compiled programs of ``mcfg`` from ``programs`` (equal configs share them)."""
    return programs.built(mcfg)


def evaluator(mcfg, n_episodes: int, seed: int, programs: Programs = PROGRAMS) -> Callable:
    """The compiled-once evaluation of ``mcfg`` (``evaluate.make_evaluator``)."""
    return programs.evaluator(mcfg, n_episodes, seed)


def seed_keys(rcfg: RunConfig) -> jax.Array:
    base = jax.random.PRNGKey(rcfg.seed)
    return jax.numpy.stack([jax.random.fold_in(base, i) for i in range(rcfg.seeds)])


def log_keys(mcfg) -> tuple[str, ...]:
    """metrics.csv's columns for ``mcfg``: its algorithm's (``registry.log_keys``), the learned
    scheduler's and the safety layer's."""
    return registry.log_keys(mcfg.algo, SCHEDULER_KEYS + SAFETY_KEYS)


def rows_of(metrics: dict, keys: tuple[str, ...]) -> list[dict]:
    """metrics.csv rows of one chunk's metrics {key: (S, n)}: one per update and seed."""
    keys = tuple(k for k in keys if k in metrics)
    m = {k: np.asarray(metrics[k]) for k in keys}
    s, n = m["update"].shape
    rows = []
    for j in range(n):
        for i in range(s):
            r = {"update": int(m["update"][i, j]), "seed": i}
            r.update({k: float(m[k][i, j]) for k in keys if k != "update"})
            rows.append(r)
    return rows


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


def _devices(mcfg, rcfg: RunConfig) -> int:
    """The device count of the run: ``run.devices``, where "auto" takes every device only for an
    algorithm whose row is ``multi_device`` (one otherwise), reduced to divide num_envs."""
    auto_ok = registry.get(mcfg.algo).multi_device
    return shd.resolve_devices(rcfg.devices if rcfg.devices != "auto" or auto_ok else 1, mcfg.num_envs)


def start_run(mcfg, rcfg: RunConfig, out: str, resume: bool, force: bool, log: Callable[[str], None],
              clock: Callable[[], float], programs: Programs, progress_bar: bool) -> cb.Run:
    """The run's state before its first chunk: the output claimed, a checkpoint of another
    config refused, the programs built, the devices chosen, the state initialised or restored."""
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
    history, evals, wall_before = [], [], 0.0
    step = ckpt.latest_step(ck_dir) if resume else None
    if resume and step is None:
        log(f"--resume: no checkpoint in {ck_dir}; starting fresh")
    if step is not None:  # a checkpoint of another config is refused before anything is built
        meta = ckpt.restore_meta(ck_dir, step)
        saved_m, saved_r = from_dict(meta["config"])
        if config_key(saved_m) != config_key(mcfg) or saved_r.seeds != rcfg.seeds or saved_r.seed != rcfg.seed:
            raise TrainConfigError(f"--resume: the checkpoint in {ck_dir} was made with a different config "
                                   f"(algo/env/mappo other than num_updates, or seeds); use a fresh --out")
    b = programs.built(mcfg)
    keys = seed_keys(rcfg)
    n_dev = _devices(mcfg, rcfg)
    shardings = b.shardings(keys, n_dev)
    if step is not None:
        state, meta, step = ckpt.restore(ck_dir, jax.eval_shape(b.init, keys), step, shardings)
        history, evals, wall_before = meta["history"], meta["evals"], meta["wall_s"]
        log(f"resumed from update {step}")
    else:
        log(f"initialising {rcfg.seeds} seeds x {mcfg.num_envs} environments of {mcfg.scenario} "
            f"(the first call compiles the resets) ...")
        state = b.init_on(shardings)(keys)
        warm = warm_start(state)
        if warm:
            pc = mcfg.pretrain
            clone = (f", {pc.rounds - 1} DAgger rounds (the clone's completion {100 * warm['pretrain_clone_completion']:.1f} %)"
                     if "pretrain_clone_completion" in warm else "")
            log(f"warm start: {pc.demonstrator}{'' if pc.backup_tau is None else ' behind the backup stage'} "
                f"({100 * warm['pretrain_demo_completion']:.1f} % completion on {warm['pretrain_episodes']:.0f} episodes"
                f"){clone}; cloning error {warm['pretrain_bc_error_start']:.3f} -> {warm['pretrain_bc_error']:.3f}, "
                f"value loss {warm['pretrain_value_loss_start']:.3f} -> {warm['pretrain_value_loss']:.3f}")
    done = int(host(state.update)[0])
    return cb.Run(mcfg=mcfg, rcfg=rcfg, out=out, ck_dir=ck_dir, main=main, log=log, clock=clock, t_call=t_call,
                  programs=programs, built=b, shardings=shardings, n_dev=n_dev, state=state, history=history,
                  evals=evals, wall_before=wall_before, done_updates=done, progress=cb.Progress(log, mcfg.num_updates,
                                                                                                done, bar=progress_bar))


def default_callbacks(run: cb.Run) -> list:
    """Console lines, TensorBoard (``run.tensorboard``), the periodic evaluation, checkpoints,
    and on the main process the tables, the GIF (``run.gif``) and results.json, in this order."""
    rcfg = run.rcfg
    out = [cb.ConsoleLog()]
    if rcfg.tensorboard and run.main:
        out.append(cb.TensorBoard(os.path.join(run.out, "tensorboard")))
    out += [cb.PeriodicEvaluation(), cb.Checkpoints(ckpt.manager(run.ck_dir, rcfg.keep_checkpoints))]
    if run.main:
        out.append(cb.Tables())
        if rcfg.gif:
            out.append(cb.Gif())
        out.append(cb.ResultsFile())
    return out


def train_loop(run: cb.Run, callbacks: list) -> dict:
    """Chunks of updates until num_updates or the wall-clock budget, the callbacks after each,
    then the final evaluation and the callbacks' end; returns the results.json payload."""
    mcfg, rcfg = run.mcfg, run.rcfg
    run.callbacks = callbacks
    total = mcfg.num_updates
    held = f" (actions held {run.built.trainer.hold} control steps)" if run.built.trainer.hold > 1 else ""
    run.log(f"training {mcfg.algo} on {mcfg.scenario}: {rcfg.seeds} seeds x {mcfg.num_envs} envs x "
            f"{mcfg.rollout_len} steps{held}, {total} updates, env batch split over {run.n_dev} of "
            f"{len(jax.devices())} {jax.devices()[0].platform} device(s)")
    run.t0 = run.clock()
    keys = log_keys(mcfg)
    while run.done_updates < total:
        if rcfg.max_wall_s and run.clock() - run.t_call >= rcfg.max_wall_s:
            run.stopped = f"time budget run.max_wall_s = {rcfg.max_wall_s:g} s reached after update {run.done_updates}"
            run.progress.line(f"stopping: {run.stopped}")
            break
        n = min(rcfg.chunk_updates, total - run.done_updates)
        if not run.built.compiled(n, run.shardings):
            run.progress.line(f"compiling the training program ({n} updates per chunk; the first chunk's time "
                              f"includes it) ...")
        run.t_chunk = run.clock()
        run.state, metrics = run.built.chunk(n, run.shardings)(run.state)
        rows = rows_of(host(metrics), keys)
        run.history.extend(rows)
        run.done_updates = int(host(run.state.update)[0])
        run.chunk_wall = run.wall()
        for c in callbacks:
            c.on_chunk(run, rows, n)
    run.progress.close()
    run.train_wall = run.wall()
    final_evaluation(run)
    results = results_payload(run)
    for c in callbacks:
        c.on_end(run, results)
    return results


def final_evaluation(run: cb.Run) -> None:
    """The evaluation of the final parameters into ``run.evals`` (and ``run.traj``): an
    evaluation of these parameters made by this call with these settings (the budget stopped the
    run right after a scheduled one) is the final one, since evaluation is deterministic in the
    parameters; otherwise it runs now."""
    rcfg = run.rcfg
    prior = run.evals[-1] if run.evaluated_at == run.done_updates else None
    if prior is None:
        run.log(cb.eval_notice(run, final=True))
        summ, run.traj = run_eval(run.mcfg, run.state.params, rcfg.eval_episodes, rcfg.eval_seed, run.programs)
    else:  # ``run.traj`` is that evaluation's
        run.log(f"final evaluation: the evaluation after update {run.done_updates} (the same parameters)")
        summ = {k: v for k, v in prior.items() if k not in ("update", "env_steps")}
    run.final = summ
    env_steps = int(host(run.state.env_steps)[0])
    run.evals = [e for e in run.evals if e["update"] != run.done_updates]
    run.evals.append({"update": run.done_updates, "env_steps": env_steps, **summ})
    for c in run.callbacks:
        c.on_eval(run, env_steps, summ, final=True)
    for line in summary_lines(summ, f"final evaluation after {run.done_updates} updates ({env_steps:,} env steps per "
                                    f"seed): {rcfg.eval_episodes} layouts (seed {rcfg.eval_seed}) x {rcfg.seeds} "
                                    f"seeds, mean +- std over seeds"):
        run.log(line)


def warm_start(state) -> dict:
    """The warm start's metrics (``algos.pretrain``), mean over seeds; {} without one."""
    info = getattr(state, "pretrain_info", None)
    return {} if not info else {k: float(np.mean(host(v))) for k, v in info.items()}


def results_payload(run: cb.Run) -> dict:
    """The results.json payload of a finished loop."""
    rcfg = run.rcfg
    files = ["metrics.csv", "evals.csv", "results.json", "reward_curve.png", "checkpoints/"]
    files += ["rollout.gif"] if rcfg.gif else []
    files += ["tensorboard/"] if any(isinstance(c, cb.TensorBoard) for c in run.callbacks) else []
    return {"config": to_dict(run.mcfg, rcfg), "updates": run.done_updates, "updates_planned": run.mcfg.num_updates,
            "stopped_early": run.stopped, "env_steps_per_seed": int(host(run.state.env_steps)[0]),
            "train_wall_s": run.train_wall, "devices": [str(d) for d in jax.devices()[:run.n_dev]],
            "processes": jax.process_count(), "jax": jax.__version__,
            "final_eval": {k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "per_seed": v}
                           for k, v in run.final.items()},
            "evals": run.evals, "files": files, **({"warm_start": warm_start(run.state)} if warm_start(run.state) else {})}


def run_training(mcfg, rcfg: RunConfig, out: str, resume: bool = False, force: bool = False,
                 log: Callable[[str], None] = print, clock: Callable[[], float] = time.perf_counter,
                 progress_bar: bool = False, programs: Programs = PROGRAMS, callbacks: list | None = None) -> dict:
    """Train ``rcfg.seeds`` seeds of ``mcfg`` into ``out`` (checkpoints/, metrics.csv,
    evals.csv, results.json, reward_curve.png, rollout.gif, tensorboard/ with
    ``rcfg.tensorboard``); with ``resume`` continue from the latest checkpoint in ``out``
    (num_updates may differ from the checkpointed run's, to extend it; every other algorithm
    field and the seeds must match). A fresh run into a directory that already holds one is
    refused (``RunExistsError``) unless ``force``. Returns the results.json payload. ``clock``
    (seconds) measures wall time and the ``rcfg.max_wall_s`` budget; ``progress_bar`` draws a
    tqdm bar over updates (for terminals) besides the ``log`` lines. ``programs``: the compile
    cache; ``callbacks``: in place of ``default_callbacks``."""
    run = start_run(mcfg, rcfg, out, resume, force, log, clock, programs, progress_bar)
    return train_loop(run, default_callbacks(run) if callbacks is None else callbacks)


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
        + cb.eval_text(PROGRAMS.has_evaluator(mcfg, n, s), n, s, rcfg.seeds))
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

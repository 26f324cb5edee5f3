"""The training loop's callbacks and the state they share (``Run``).

The loop (``runner.train_loop``) runs chunks of updates; after each chunk it calls every
callback's ``on_chunk(run, rows, n)``; evaluations call ``on_eval(run, env_steps, summary,
final)``; after the final evaluation ``on_end(run, results)``. The default list
(``runner.default_callbacks``): ``ConsoleLog`` (progress lines, bar, rate and time left),
``TensorBoard``, ``PeriodicEvaluation`` (every ``run.eval_every`` updates), ``Checkpoints``,
``Tables`` (metrics.csv, evals.csv, reward_curve.png), ``Gif`` (rollout.gif) and
``ResultsFile`` (results.json).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Callable, Optional

import numpy as np

from tamarl_jax.train import checkpoint as ckpt
from tamarl_jax.train import plots
from tamarl_jax.train.config import to_dict
from tamarl_jax.train.evaluate import unstack
from tamarl_jax.train.programs import host, run_eval
from tamarl_jax.train.progress import Progress, fmt_s

__all__ = ["Run", "Callback", "ConsoleLog", "TensorBoard", "PeriodicEvaluation", "Checkpoints", "Tables", "Gif",
           "ResultsFile", "Progress", "eval_notice", "eval_text"]


@dataclasses.dataclass
class Run:
    """A training run as the loop and its callbacks see it: the configs, the output folder, the
    compiled programs and the state, the history of update rows and evaluations, and the clocks
    (``t_call`` when the call started, ``t0`` when the loop started, ``t_chunk`` when the last
    chunk started; ``wall_before`` the wall time of the runs before a resume)."""

    mcfg: Any
    rcfg: Any
    out: str
    ck_dir: str
    main: bool
    log: Callable[[str], None]
    clock: Callable[[], float]
    t_call: float
    programs: Any
    built: Any
    shardings: Any
    n_dev: int
    state: Any
    history: list
    evals: list
    wall_before: float
    done_updates: int
    progress: Progress
    callbacks: list = dataclasses.field(default_factory=list)
    t0: float = 0.0
    t_chunk: float = 0.0
    chunk_wall: float = 0.0
    stopped: Optional[str] = None
    evaluated_at: Optional[int] = None
    traj: Any = None
    final: Optional[dict] = None
    train_wall: float = 0.0

    def wall(self) -> float:
        """Training wall time so far [s], the runs before a resume included."""
        return self.wall_before + self.clock() - self.t0


class Callback:
    """Does nothing; subclasses override what they need."""

    def on_chunk(self, run: Run, rows: list[dict], n: int) -> None:
        pass

    def on_eval(self, run: Run, env_steps: int, summary: dict, final: bool) -> None:
        pass

    def on_end(self, run: Run, results: dict) -> None:
        pass


def _nanmean(xs) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return float(np.mean(xs)) if xs else float("nan")


def eval_text(compiled: bool, episodes: int, seed: int, seeds: int, final: bool = False) -> str:
    """The line printed before an evaluation (which compiles on its first call)."""
    return (f"{'final ' if final else ''}evaluation: {episodes} layouts (seed {seed}) x {seeds} seeds, deterministic and "
            f"stochastic policy{'' if compiled else ', compiling'} ...")


def eval_notice(run: Run, final: bool = False) -> str:
    r = run.rcfg
    return eval_text(run.programs.has_evaluator(run.mcfg, r.eval_episodes, r.eval_seed), r.eval_episodes, r.eval_seed,
                     r.seeds, final)


class ConsoleLog(Callback):
    """One line per chunk (updates, env steps, wall time, env steps/s per seed and the training
    time left from the second chunk on, the chunk's training episodes) and the bar's advance."""

    def __init__(self):
        self.first = None

    def on_chunk(self, run, rows, n):
        r, total, done = run.rcfg, run.mcfg.num_updates, run.done_updates
        last = [x for x in rows if x["update"] == done]
        ret = _nanmean(x["episode_return"] for x in rows)
        episodes = (f"return {ret:.3f}  completion {100 * _nanmean(x['completion_rate'] for x in rows):.1f}%  "
                    f"entangled {100 * _nanmean(x['episode_entangled'] for x in rows):.1f}%"
                    if not math.isnan(ret) else "no training episode ended in this chunk")
        if self.first is None:
            self.first = (run.clock(), done)  # the first chunk's time includes the compile
            eta, rate, left = "", None, None
        else:
            per_update = (run.clock() - self.first[0]) / (done - self.first[1])
            left = per_update * (total - done)
            if r.max_wall_s:
                left = min(left, max(r.max_wall_s - (run.clock() - run.t_call), 0.0))
            rate = n * run.mcfg.env_steps_per_update / max(run.clock() - run.t_chunk, 1e-9)
            eta = f"  {rate:,.0f} env steps/s per seed  training left {fmt_s(left)}"
        run.progress.advance(n, rate, left)
        run.progress.line(f"update {done}/{total}  env steps/seed {int(last[0]['env_steps'])}  "
                          f"wall {run.chunk_wall:.1f}s{eta}  {episodes}")

    def on_eval(self, run, env_steps, summ, final):
        if final:
            return
        m = lambda k: np.mean(summ[k])
        run.progress.line(f"  eval: reward {m('eval_reward'):.3f}  completion {m('completion_rate'):.1f}%  "
                          f"entanglement {m('entanglement_rate'):.1f}%  idle {m('idle_rate'):.1f}%  "
                          f"(stochastic: completion {m('stochastic_completion_rate'):.1f}%  "
                          f"entanglement {m('stochastic_entanglement_rate'):.1f}%)")


class TensorBoard(Callback):
    """TensorBoard event files of every update row and evaluation."""

    def __init__(self, directory: str):
        from tamarl_jax.train.tblog import TensorBoardLog

        self.tb = TensorBoardLog(directory)

    def on_chunk(self, run, rows, n):
        self.tb.updates(rows)

    def on_eval(self, run, env_steps, summ, final):
        self.tb.evaluation(env_steps, summ)

    def on_end(self, run, results):
        self.tb.close()


class PeriodicEvaluation(Callback):
    """The deterministic and stochastic evaluation every ``run.eval_every`` updates (not after
    the last chunk: the final evaluation follows it)."""

    def on_chunk(self, run, rows, n):
        r, done = run.rcfg, run.done_updates
        if not (r.eval_every and done % r.eval_every == 0 and done < run.mcfg.num_updates):
            return
        env_steps = int([x for x in rows if x["update"] == done][0]["env_steps"])
        run.progress.line(eval_notice(run))
        summ, run.traj = run_eval(run.mcfg, run.state.params, r.eval_episodes, r.eval_seed, run.programs)
        run.evals.append({"update": done, "env_steps": env_steps, **summ})
        run.evaluated_at = done
        for c in run.callbacks:
            c.on_eval(run, env_steps, summ, final=False)


class Checkpoints(Callback):
    """An orbax checkpoint after every chunk: the state, and as metadata the config, the update,
    the history, the evaluations and the wall time (what ``--resume`` needs); the manager is
    closed at the end."""

    def __init__(self, mgr):
        self.mgr = mgr

    def on_chunk(self, run, rows, n):
        ckpt.save(self.mgr, run.done_updates, run.state,
                  {"config": to_dict(run.mcfg, run.rcfg), "update": run.done_updates, "history": run.history,
                   "evals": run.evals, "wall_s": run.chunk_wall})

    def on_end(self, run, results):
        self.mgr.close()


class Tables(Callback):
    """metrics.csv (a row per update and seed), evals.csv (a row per evaluation and seed) and
    reward_curve.png."""

    def on_end(self, run, results):
        plots.write_csv(os.path.join(run.out, "metrics.csv"), run.history)
        plots.write_csv(os.path.join(run.out, "evals.csv"), [r for e in run.evals for r in _eval_rows(e)])
        plots.reward_curve(os.path.join(run.out, "reward_curve.png"), run.history,
                           title=f"{run.mcfg.algo} / {run.mcfg.scenario}: training episode return")


class Gif(Callback):
    """rollout.gif of the final evaluation's episode (seed 0, layout 0, deterministic policy)."""

    def on_end(self, run, results):
        from tamarl_jax.envs.render import save_rollout

        run.log("rendering rollout.gif (seed 0, evaluation layout 0, deterministic policy) ...")
        save_rollout(run.built.trainer.env, unstack(host(run.traj)), os.path.join(run.out, "rollout.gif"),
                     frames=run.rcfg.gif_frames)


class ResultsFile(Callback):
    """results.json, and the closing line naming the files written."""

    def on_end(self, run, results):
        plots.write_json(os.path.join(run.out, "results.json"), results)
        run.log(f"wrote {', '.join(results['files'])} to {run.out}")


def _eval_rows(e: dict) -> list[dict]:
    """evals.csv rows of one evaluation: one per seed, every metric a number."""
    n = len(next(v for v in e.values() if isinstance(v, list)))
    return [{**{k: v for k, v in e.items() if not isinstance(v, list)}, "seed": i,
             **{k: v[i] for k, v in e.items() if isinstance(v, list)}} for i in range(n)]

"""Command line: ``tamarl train``, ``tamarl eval`` and ``tamarl compare`` (also ``python -m tamarl_jax.cli``)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

BASELINES = ("reach", "no_cross", "shape_check")  # envs.scripted.BASELINES, repeated so that parsing does not import JAX
SAFETY_MODES = ("off", "monitor", "active")  # safety.MODES, likewise
SAFETY_CONSTRAINTS = ("tp", "pairs", "none")  # safety.CONSTRAINTS, likewise


def _backup_tau(text):
    """--backup-tau: 'none' (no backup stage) or a number (its range is checked by SafetyConfig)."""
    if text == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--backup-tau must be a number in (0, 10) or 'none', got {text!r}") from None


def _positive_or_auto(name):
    ints = _positive(name)

    def parse(text):
        if text == "auto":
            return text
        try:
            return ints(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer or 'auto', got {text!r}") from None

    return parse


def _positive(name):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}")
        return v
    return parse


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tamarl", description="Train and evaluate multi-agent policies of soft arms.")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train several seeds under vmap, checkpointing between chunks")
    t.add_argument("--config", default="simple",
                   help="training YAML path, or the name of a shipped config in configs/: simple (default), "
                        "simple_hour, simple_hour_scratch, simple_hour_backup, simple_full, simple_gpu, medium_gpu, "
                        "medium_full_gpu, complex, complex_gpu, tiny")
    t.add_argument("--algo", metavar="NAME",
                   help="override the config's algo: a name of the algorithm table (tamarl_jax/algos/registry.py: "
                        "mappo, ta_mappo, happo, hatrpo and the off-policy families with their ta_ variants); an "
                        "unknown name is refused with the list")
    t.add_argument("overrides", nargs="*", metavar="SECTION.FIELD=VALUE",
                   help="dotted overrides of the config, validated like the YAML, e.g. mappo.ent_coef=0.02 "
                        "run.seeds=5 env.schedule.time_window=40")
    t.add_argument("--seeds", type=_positive("--seeds"), help="number of seeds trained together")
    t.add_argument("--steps", type=_positive("--steps"),
                   help="env steps per seed; sets num_updates = ceil(steps / (num_envs * rollout_len * action_repeat))")
    t.add_argument("--time-budget", type=float, metavar="SECONDS",
                   help="wall-clock budget of this invocation (sets run.max_wall_s): no chunk starts after it")
    t.add_argument("--out", default="runs/train", help="output directory (default runs/train)")
    t.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    t.add_argument("--force", action="store_true",
                   help="start afresh even if --out holds a run (its checkpoints and output files are replaced)")
    t.add_argument("--tensorboard", action="store_true",
                   help="also write TensorBoard event files to OUT/tensorboard (sets run.tensorboard)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (the per-chunk lines remain)")
    t.add_argument("--safety", choices=SAFETY_MODES,
                   help="override the config's safety-layer mode: off, monitor (record what the layer would "
                        "change) or active (execute the projected action)")
    t.add_argument("--devices", type=_positive_or_auto("--devices"),
                   help="devices to split the environment batch over (sets run.devices; num_envs must be a "
                        "multiple): one model trained on all of them, gradients averaged over the whole batch; "
                        "'auto': all devices, on a CPU one per core")
    e = sub.add_parser("eval", help="evaluate the latest checkpoint of a run, or a scripted baseline, on the fixed evaluation layouts")
    who = e.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="run directory, its checkpoints/ folder, or one step folder (checkpoints/80)")
    who.add_argument("--policy", choices=BASELINES,
                     help="scripted baseline: reach (topology-blind reach controller, nearest-arm scheduler), "
                          "no_cross (the same controller, a scheduler that never sends an arm across another) or "
                          "shape_check (a scheduler that checks the static shape at the target for contact and |Lk|)")
    e.add_argument("--scenario", default="simple", help="scenario of --policy (name or YAML path, default simple)")
    e.add_argument("--episodes", type=_positive("--episodes"), help="evaluation layouts (default: the run's; 32 for --policy)")
    e.add_argument("--seed", type=int, help="evaluation layout seed (default: the run's; 12345 for --policy)")
    e.add_argument("--step", type=int, help="update of the checkpoint to evaluate (default: the latest, or the step folder's)")
    e.add_argument("--out", help="write the evaluation JSON here")
    e.add_argument("--safety", choices=SAFETY_MODES,
                   help="safety-layer mode: of a --policy evaluation (default monitor: the intervention rate is "
                        "reported, the actions unchanged), or of a --checkpoint evaluation in place of its run's "
                        "(default: the run's layer), e.g. active to put a policy trained without the layer behind it")
    e.add_argument("--safety-constraint", choices=SAFETY_CONSTRAINTS,
                   help="the layer's projection (safety.constraint): tp, pairs, or none (the backup stage alone)")
    e.add_argument("--backup-tau", type=_backup_tau, default=argparse.SUPPRESS,
                   help="the layer's backup bound on |Lk| (safety.backup_tau), a number in (0, 10), or 'none' (no "
                        "backup stage)")
    c = sub.add_parser("compare", help="plot finished runs side by side: learning curves and final metrics with 95 %% confidence intervals over seeds")
    c.add_argument("runs", nargs="+", help="run directories written by tamarl train")
    c.add_argument("--labels", help="comma-separated legend labels, one per run (default: directory names)")
    c.add_argument("--out", default="compare.png", help="PNG to write (default compare.png)")
    return p


def _parse(argv):
    """The arguments; ``train``'s dotted overrides may stand anywhere among its options."""
    p = parser()
    args, rest = p.parse_known_args(argv)
    if rest and (args.command != "train" or any(a.startswith("-") or "=" not in a for a in rest)):
        p.error(f"unrecognized arguments: {' '.join(rest)}")
    if args.command == "train":
        args.overrides = list(args.overrides) + rest
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    from tamarl_jax.train.config import TrainConfigError, load_config

    try:
        if args.command == "train":
            import dataclasses

            from tamarl_jax.train.runner import run_training
            from tamarl_jax.train.sharding import init_distributed

            init_distributed()

            mcfg, rcfg = load_config(args.config, algo=args.algo, seeds=args.seeds, overrides=args.overrides)
            if args.resume and args.force:
                raise TrainConfigError("--resume continues the run in --out and --force replaces it: give one of them")
            if args.safety is not None:
                mcfg = dataclasses.replace(mcfg, safety=dataclasses.replace(mcfg.safety, mode=args.safety))
            if args.tensorboard:
                rcfg = dataclasses.replace(rcfg, tensorboard=True)
            if args.devices is not None:
                rcfg = dataclasses.replace(rcfg, devices=args.devices)
            if args.time_budget is not None:
                if not args.time_budget > 0:
                    raise TrainConfigError(f"--time-budget must be a positive number of seconds, got {args.time_budget}")
                rcfg = dataclasses.replace(rcfg, max_wall_s=args.time_budget).validate()
            if args.steps is not None:
                per = mcfg.env_steps_per_update
                mcfg = dataclasses.replace(mcfg, num_updates=max(1, math.ceil(args.steps / per))).validate()
            run_training(mcfg, rcfg, args.out, resume=args.resume, force=args.force, log=lambda s: print(s, flush=True),
                         progress_bar=not args.no_progress and sys.stdout.isatty())
        elif args.command == "compare":
            from tamarl_jax.train.plots import compare_runs

            labels = args.labels.split(",") if args.labels else None
            summary = compare_runs(args.out, args.runs, labels)
            ci = lambda v, k, f: f"{v[k]:{f}} [{v[k + '_ci'][0]:{f}}, {v[k + '_ci'][1]:{f}}]"
            print("final evaluation, mean [95 % bootstrap CI over seeds]:")
            for lab, v in summary.items():
                print(f"{lab}: final eval completion {v['completion_rate']:.1f}% [{v['completion_rate_ci'][0]:.1f}, "
                      f"{v['completion_rate_ci'][1]:.1f}]  entanglement {ci(v, 'entanglement_rate', '.1f')} %  "
                      f"idle {ci(v, 'idle_rate', '.1f')} %  reward {ci(v, 'eval_reward', '.3f')}  ({v['seeds']} seeds)")
            table = os.path.splitext(args.out)[0] + ".json"
            with open(table, "w") as f:
                json.dump(summary, f, indent=2)
            print(f"wrote {args.out} and {table}")
        else:
            from tamarl_jax.train.runner import evaluate_checkpoint, evaluate_baseline

            layer = {k: v for k, v in (("mode", args.safety), ("constraint", args.safety_constraint)) if v is not None}
            if hasattr(args, "backup_tau"):  # given ('none' is a value: no backup stage)
                layer["backup_tau"] = args.backup_tau
            if args.policy:
                if args.step is not None:
                    raise TrainConfigError("--step selects a checkpoint of a run: use it with --checkpoint, not --policy")
                from tamarl_jax.safety import SafetyConfig

                res = evaluate_baseline(args.policy, args.scenario, args.episodes or 32,
                                        12345 if args.seed is None else args.seed, log=lambda s: print(s, flush=True),
                                        safety=SafetyConfig(**{"mode": "monitor", **layer}))
            else:
                res = evaluate_checkpoint(args.checkpoint, args.episodes, args.seed, log=lambda s: print(s, flush=True),
                                          step=args.step, safety=layer)
            if args.out:
                os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
                with open(args.out, "w") as f:
                    json.dump(res, f, indent=2)
    except (TrainConfigError, FileNotFoundError) as e:
        print(f"tamarl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"tamarl {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

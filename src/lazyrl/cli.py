"""The ``lazyrl`` command: list, run, resume, plot, reproduce, train, evaluate, bench
(docs/design.md §2.1).

Bad input — an unknown env, agent or experiment, an unknown option, a count below 1, a
folder without the run files — prints one line on stderr naming the problem, writes
nothing and exits with status 2. A run whose cells failed exits with status 1 after
writing what finished. Warnings (a cell that runs again, a file that names code, which is
never imported) print as one ``lazyrl: warning:`` line each.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

if TYPE_CHECKING:
    from lazyrl.experiments.backends import Backend

_ENV_SUMMARIES = {
    "lazyrl/CartCenteringSmall-v0": "cart-centering CC-A, Figure 1 (Δt 0.2 s, world ±1, 50 steps)",
    "lazyrl/CartCentering-v0": "cart-centering CC-B, Figure 3 (Δt 0.5 s, world ±2, 40 steps)",
    "lazyrl/CartPole-v0": "cart-pole balancing with a continuous force (500 steps)",
    "lazyrl/LaneFollowing-v0": "lane following on a curved road, steering (600 steps)",
    "lazyrl/Tailgating-v0": "car following: a safe gap at the highest speed (1200 steps)",
}


class _BadInput(Exception):
    """An argument error: one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kw: Any) -> None:
        # no abbreviations: "--seed 2" must not be taken silently as "--seeds 2"
        kw.setdefault("allow_abbrev", False)
        super().__init__(*args, **kw)

    def error(self, message: str) -> NoReturn:
        raise _BadInput(message)


def _at_least(minimum: int, text: str) -> int:
    """``text`` as an integer of at least ``minimum``, or argparse's error naming it."""
    try:
        value = int(text)
    except ValueError:
        what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
    return value


def _positive(text: str) -> int:
    return _at_least(1, text)


def _non_negative(text: str) -> int:
    return _at_least(0, text)


def _engine_options(p: argparse.ArgumentParser) -> None:
    """--backend, --scheduler and --address (docs/cluster.md)."""
    p.add_argument("--backend", choices=("loky", "dask", "ray"), default="loky",
                   help="where the cells run: local processes (loky, the default), "
                        "dask.distributed or Ray")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --backend dask: a running scheduler (default: a local "
                        "cluster of --jobs workers)")
    p.add_argument("--address", metavar="ADDRESS",
                   help="with --backend ray: a running Ray cluster (default: a local Ray "
                        "with --jobs CPUs)")


def _engine(args: argparse.Namespace) -> Backend:
    """The run's backend and cluster address, or ``_BadInput`` for a mismatched pair."""
    if args.scheduler is not None and args.backend != "dask":
        raise _BadInput("--scheduler is a dask scheduler's address; it needs --backend dask")
    if args.address is not None and args.backend != "ray":
        raise _BadInput("--address is a Ray cluster's address; it needs --backend ray")
    from lazyrl.experiments.backends import Backend

    return Backend(args.backend, args.scheduler or args.address)


def _parser() -> _Parser:
    from lazyrl._version import __version__

    p = _Parser(prog="lazyrl", description="Sample-efficient RL in continuous domains.")
    p.add_argument("--version", action="version", version=f"lazyrl {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list envs, agents and experiments")

    run = sub.add_parser("run", help="run an experiment into a run folder")
    run.add_argument("experiment",
                     help="a registered experiment name, or a JSON or TOML experiment file")
    run.add_argument("--seeds", type=_positive, help="number of seeds (0 .. N-1)")
    run.add_argument("--trials", type=_positive, help="trials per run")
    run.add_argument("--jobs", type=_positive, help="parallel worker processes")
    run.add_argument("--out", help="the run folder (default runs/<name>-<timestamp>)")
    run.add_argument("--quick", action="store_true", help="the experiment's quick mode")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    _engine_options(run)
    run.add_argument("--env", action="append", metavar="ENV", help="only this env (repeatable)")
    run.add_argument(
        "--agent", action="append", metavar="AGENT", help="only this agent label (repeatable)"
    )

    resume = sub.add_parser(
        "resume", help="finish an interrupted run in its folder (finished cells are kept)",
        description="Finish an interrupted run in its folder. A cell is kept only when it "
        "matches the run (task, seed, trials and the hash of the config it ran under); the "
        "others run again, with a warning. A config.json edited since the run started is "
        "refused, naming the changed keys.")
    resume.add_argument("run_dir")
    resume.add_argument("--jobs", type=_positive, help="parallel worker processes")
    resume.add_argument("--quiet", action="store_true", help="no progress bar")
    _engine_options(resume)
    resume.add_argument("--partial", action="store_true",
                        help="run nothing: write the run files from the cells finished so far")
    resume.add_argument("--fresh", action="store_true",
                        help="start the experiment of RUN_DIR/config.json (edited or not) "
                        "afresh in a new folder; RUN_DIR is left as it is")
    resume.add_argument("--out", help="with --fresh: the new folder (default "
                        "<name>-<timestamp> beside RUN_DIR)")

    plot = sub.add_parser("plot", help="redraw a run folder's plots and analysis from its files")
    plot.add_argument("run_dir")

    rep = sub.add_parser("reproduce", help="run the paper's experiments and write report.md")
    rep.add_argument("--quick", action="store_true", help="fewer seeds and trials")
    rep.add_argument("--out", help="output folder (default results/reproduce-<timestamp>)")
    rep.add_argument("--jobs", type=_positive, help="parallel worker processes")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    _engine_options(rep)

    train = sub.add_parser("train", help="train one agent on one env and save a checkpoint")
    train.add_argument("env", help="an env id (lazyrl/CartPole-v0, or CartPole-v0)")
    train.add_argument("--agent", required=True, help="a registered agent (lazyrl list)")
    train.add_argument("--preset", help="one of the agent's presets (ps-10, dyna-100, ...)")
    train.add_argument("--trials", type=_positive, default=10, help="trials (default 10)")
    train.add_argument("--seed", type=_non_negative, default=0, help="the agent's seed")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="a setting (repeatable; the value is read as JSON)")
    train.add_argument("--save", required=True, metavar="PATH", help="the checkpoint to write")

    ev = sub.add_parser("evaluate", help="greedy episodes of a saved agent (and a GIF)")
    ev.add_argument("checkpoint")
    ev.add_argument("--env", help="the env (default: the one it was trained on)")
    ev.add_argument("--episodes", type=_positive, default=5, help="episodes (default 5)")
    ev.add_argument("--gif", metavar="PATH", help="write the first episode as an animated GIF")

    bench = sub.add_parser("bench", help="run a benchmark and write its JSON")
    bench.add_argument("name")
    bench.add_argument("--out", help="the JSON file (default bench-<name>.json)")
    bench.add_argument("--quick", action="store_true", help="a smaller benchmark")
    return p


def _cmd_list() -> int:
    import lazyrl
    from lazyrl.agents.registry import agent_spec
    from lazyrl.experiments.catalog import get_experiment, list_experiments, paper_experiments

    print("envs:")
    for env_id in lazyrl.ENV_IDS:
        print(f"  {env_id:30s} {_ENV_SUMMARIES.get(env_id, '')}")
    print("agents (a preset's settings on the next line; override any with make_agent):")
    for name in lazyrl.list_agents():
        spec = agent_spec(name)
        print(f"  {name:30s} {spec.summary}")
        if spec.defaults:
            settings = ", ".join(f"{k}={v!r}" for k, v in spec.defaults.items())
            print(textwrap.fill(settings, width=100, initial_indent=" " * 35,
                                subsequent_indent=" " * 35))
    print("experiments:")
    paper = set(paper_experiments())
    for name in list_experiments():
        text = get_experiment(name).description.split(". ")[0].rstrip(".")
        tag = " [reproduce]" if name in paper else ""
        print(f"  {name:30s} {text}{tag}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from lazyrl.experiments.runner import load_experiment, run_experiment

    engine = _engine(args)
    config = load_experiment(args.experiment)
    if args.env or args.agent:
        config = config.select(envs=args.env, agents=args.agent)
    path = run_experiment(
        config,
        out=args.out,
        seeds=args.seeds,
        trials=args.trials,
        jobs=args.jobs,
        quick=args.quick,
        progress=False if args.quiet else None,
        backend=engine,
    )
    _print_claims(path)
    print(f"results in {path}")
    return 0


def _print_claims(run_dir: Path) -> None:
    """The run's claims table (also in its analysis.md), when its experiment has one."""
    from lazyrl.experiments.analysis import claim_counts, claims_table
    from lazyrl.experiments.runfiles import load_run

    claims = load_run(run_dir).summary.get("claims") or []
    if claims:
        print(f"Claims ({claim_counts(claims)}):\n\n{claims_table(claims)}")


def _cmd_resume(args: argparse.Namespace) -> int:
    from lazyrl.experiments.runner import resume_run

    if args.fresh and args.partial:
        raise _BadInput("--fresh and --partial do not go together: --partial runs nothing, "
                        "--fresh runs everything anew")
    if args.out is not None and not args.fresh:
        raise _BadInput("--out is the folder of a fresh start; it needs --fresh")
    engine = _engine(args)
    path = resume_run(args.run_dir, jobs=args.jobs, progress=False if args.quiet else None,
                      partial=args.partial, fresh=args.fresh, out=args.out, backend=engine)
    _print_claims(path)
    print(f"results in {path}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from lazyrl.experiments.plots import plot_run
    from lazyrl.experiments.runner import reanalyze

    for p in plot_run(args.run_dir):
        print(f"wrote {p}")
    analysis = reanalyze(args.run_dir)
    if analysis is not None:
        print(f"wrote {analysis}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from lazyrl.experiments.report import reproduce

    progress = False if args.quiet else None
    path = reproduce(out=args.out, quick=args.quick, jobs=args.jobs, progress=progress,
                     backend=_engine(args))
    print(f"report in {path}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from lazyrl.train_commands import train

    for line in train(args.env, args.agent, args.save, preset=args.preset, trials=args.trials,
                      seed=args.seed, settings=args.set):
        print(line)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from lazyrl.train_commands import evaluate_checkpoint

    for line in evaluate_checkpoint(args.checkpoint, args.env, args.episodes, args.gif):
        print(line)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from lazyrl.bench import run_benchmark

    path = run_benchmark(args.name, out=args.out, quick=args.quick)
    print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``lazyrl`` command line; return the exit status (0 ok, 1 failed, 2 bad input).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after ``lazyrl`` (default ``sys.argv[1:]``).
    """
    from lazyrl.experiments.runner import RunFailedError

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        return _main(argv, RunFailedError)


def _main(argv: Sequence[str] | None, run_failed: type[Exception]) -> int:
    from lazyrl.experiments.backends import BackendUnavailableError

    try:
        args = _parser().parse_args(list(argv) if argv is not None else None)
        commands = {
            "list": lambda: _cmd_list(),
            "run": lambda: _cmd_run(args),
            "resume": lambda: _cmd_resume(args),
            "plot": lambda: _cmd_plot(args),
            "reproduce": lambda: _cmd_reproduce(args),
            "bench": lambda: _cmd_bench(args),
            "train": lambda: _cmd_train(args),
            "evaluate": lambda: _cmd_evaluate(args),
        }
        return commands[args.command]()
    except BrokenPipeError:  # the output's reader stopped reading (``| head``): not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except SystemExit as exc:  # --help and --version exit through argparse
        return exc.code if isinstance(exc.code, int) else 0
    except (_BadInput, ValueError, TypeError, BackendUnavailableError,
            FileNotFoundError) as exc:
        print(f"lazyrl: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except run_failed as exc:
        print(f"lazyrl: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException | Warning | str) -> str:
    return " ".join(str(exc).split())


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: TextIO | None = None, line: str | None = None) -> None:
    """Warnings as the command's own one-line notices (the source line means nothing to a
    user of the command)."""
    print(f"lazyrl: warning: {_one_line(message)}", file=file or sys.stderr)

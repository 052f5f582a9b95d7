"""The ``neatq`` command line: ``neatq train``, ``evaluate``, ``report``, ``tasks``,
``bench``.

User mistakes (bad configs, overrides, run directories, missing checkpoints,
sizes the machine cannot hold, a run directory another process is using) and
failures (a full disk, damaged artefacts) print one line ``neatq: error: ...``
and exit 2. During training, SIGINT/SIGTERM save a checkpoint and exit 130/143
with the ``neatq train --resume`` line to continue; a second Ctrl-C aborts at
once (exit 130, earlier checkpoints kept). ``train`` holds the run directory's
lock for the whole run; ``evaluate`` reads under a shared lock and writes
nothing but ``--out FILE``. docs/guarantees.md has the whole contract.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import logging
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

# _host_devices must load before JAX does: it sets XLA_FLAGS (one host device/core).
from neatq_jax import __version__, _host_devices, experiments  # noqa: F401

# isort: split
import jax

from neatq_jax import checkpoint, distributed, resources, runlock, training
from neatq_jax import config as C
from neatq_jax.checkpoint import Interrupted, RememberedInterrupt
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir, claim_default, dumps, file_target, write_atomic


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="neatq",
        description="NEAT+Q and the 2007 torso-biped thesis experiments in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"neatq {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _train_parser(sub)
    _evaluate_parser(sub)
    _report_parser(sub)
    _other_parsers(sub)
    return parser


def _train_parser(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser(
        "train",
        help="run an experiment from a TOML config",
        description="Run the experiment named by the config's `task` key and write "
        "a run directory (config.toml, metrics.jsonl, summary.json, checkpoints, "
        "artefacts). `--resume RUN_DIR` continues a stopped run from its latest "
        "checkpoint.",
    )
    train.add_argument(
        "config",
        nargs="?",
        help="a TOML config: a path, or the name of a packaged config such as "
        "walker_neatq (neatq config --list); optional with --resume, which then "
        "uses RUN_DIR/config.toml",
    )
    train.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR from its latest complete checkpoint",
    )
    train.add_argument("--out", help="run directory (default: runs/<config>-<time>)")
    train.add_argument("--seed", type=int, help="override the config's seed")
    train.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value (repeatable), e.g. qlearning.episodes=1000",
    )
    train.add_argument(
        "--force",
        action="store_true",
        help="reuse an --out directory that holds another run; with --resume, "
        "accept a config that differs from the saved one",
    )
    train.add_argument("--quiet", action="store_true", help="no progress output")
    train.add_argument("--no-report", action="store_true",
                       help="do not draw the report (RUN_DIR/report/) at the end")
    train.add_argument(
        "--processes", type=int, default=1, metavar="N",
        help="run as N local processes of one jax.distributed run (selection "
        "groups over all of them; each gets cores/N host devices). For several "
        "hosts set NEATQ_COORDINATOR, NEATQ_NUM_PROCESSES and NEATQ_PROCESS_ID "
        "instead (see the README)")


def _evaluate_parser(sub: argparse._SubParsersAction) -> None:
    evaluate = sub.add_parser(
        "evaluate",
        help="re-run the evaluation of a finished run",
        description="Re-run the evaluation of a run directory's saved network "
        "(tabular: the greedy rollouts; NEAT+Q: the frozen greedy episode, 100 frozen "
        "ε-greedy replays and N greedy episodes from perturbed starts) and print it "
        "as JSON. Writes nothing unless --out.",
    )
    evaluate.add_argument("run_dir", help="a run directory written by `neatq train`")
    evaluate.add_argument(
        "--perturb", type=int, metavar="N",
        help="NEAT+Q: N frozen greedy episodes from perturbed starts (walker: angles "
        "±0.05 rad, rates ±0.1 rad/s; pendulum: ±0.1 rad, ±0.1 rad/s); default 100")
    evaluate.add_argument(
        "--perturb-scale", type=float, default=1.0, metavar="S",
        help="NEAT+Q: the perturbed starts at S × that size (e.g. 2e-4: ±10 µrad "
        "for the walker; a walk that such a nudge ends is no gait); default 1")
    evaluate.add_argument("--out", metavar="FILE",
                          help="also write the JSON to FILE (nothing else is written)")


def _other_parsers(sub: argparse._SubParsersAction) -> None:
    """``config``, ``tasks`` and ``bench``."""
    config = sub.add_parser(
        "config",
        help="print a config with every default filled in and documented",
        description="Print the resolved config NAME (a packaged config such as "
        "walker_neatq, or a path) with every field's default and doc; --list names "
        "the packaged configs.",
    )
    config.add_argument("name", nargs="?", help="packaged config name or TOML path")
    config.add_argument("--list", action="store_true", help="list packaged configs")

    sub.add_parser(
        "tasks",
        help="list the experiments a config can name",
        description="List the values `task = ...` can take.",
    )

    # No options of its own: everything after `bench` goes to vs_thesis.py,
    # `neatq bench --help` included.
    sub.add_parser(
        "bench",
        add_help=False,
        help="time the thesis workloads vs the thesis and same-machine peers "
        "(needs a source checkout)",
        description="Run benchmarks/vs_thesis.py of a source checkout with the "
        "remaining arguments, e.g. `neatq bench --quick`. It needs the repository "
        "(git clone, then pip install -e .): an installed wheel has no benchmarks/ "
        "folder, and then `neatq bench` stops with a one-line error.",
    )


# -- neatq report (issue 14) ---------------------------------------------------


def _report_parser(sub: argparse._SubParsersAction) -> None:
    report = sub.add_parser(
        "report",
        help="draw a run's figures and tables (report.md, index.html)",
        description="Draw everything a run directory holds (the thesis' figures "
        "for its task, the per-generation curves, the network) into RUN_DIR/report/ "
        "with a report.md and an index.html. Several runs of one task give an "
        "aggregate (mean ± sd and min-max over the runs beside the thesis, "
        "overlaid curves, each run's own report under runs/), by default in "
        "report/ of their common parent directory. Needs matplotlib.",
    )
    report.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                        help="run directories written by `neatq train`")
    report.add_argument("--out", metavar="DIR",
                        help="report directory (default: RUN_DIR/report, or "
                        "report/ in the runs' common parent); an existing one "
                        "is replaced only if it holds an earlier report")


def _report(args: argparse.Namespace) -> int:
    from neatq_jax.report import build_report

    out = build_report(args.run_dirs, args.out)
    print(f"neatq: wrote {out / 'index.html'}")
    return 0


def _hooks(run: RunDir, progress: Progress, report: bool) -> list[training.Hook]:
    """Metrics and progress, and the report at the end unless ``--no-report``."""
    from neatq_jax.report.hook import ReportHook  # no matplotlib until it runs

    hooks = [training.MetricsHook(run), training.ProgressHook(progress)]
    return [*hooks, ReportHook(progress)] if report else hooks


# ------------------------------------------------------------------------------

BENCH_SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "vs_thesis.py"


def _bench(argv: list[str]) -> int:
    """``neatq bench ARGS``: ``benchmarks/vs_thesis.py``'s ``main(ARGS)``."""
    import importlib.util

    if not BENCH_SCRIPT.is_file():
        raise C.ConfigError(
            f"bench: {BENCH_SCRIPT} not found; `neatq bench` needs a source checkout "
            "(git clone, then pip install -e .)"
        )
    spec = importlib.util.spec_from_file_location("neatq_bench_vs_thesis", BENCH_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv, prog="neatq bench")


@runlock.session()  # the run directory's lock lasts as long as the command
def _train(args: argparse.Namespace) -> int:
    if args.seed is not None and args.seed < 0:
        raise C.ConfigError(f"--seed: must be >= 0, got {args.seed}")
    if args.resume is None and args.config is None:
        raise C.ConfigError("train: give a CONFIG file, or --resume RUN_DIR")
    if args.out is not None and not args.out.strip():
        raise C.ConfigError("--out: empty; give a directory or leave --out out")
    prepare = _prepare_new if args.resume is None else _prepare_resume
    cfg, exp, run = (_prepare_shared(args, prepare) if distributed.multi()
                     else prepare(args))
    primary = distributed.is_primary()
    progress = Progress(quiet=args.quiet or not primary)
    progress.message(f"neatq: task {cfg['task']}, seed {cfg['seed']}, "
                     f"{'resuming ' if args.resume else ''}run dir {run.path}"
                     + (f", {jax.process_count()} processes"
                        if distributed.multi() else ""))
    with _resume_hint(run):
        program = exp.program(cfg, run, progress)
        summary = training.train(program, cfg, run, progress,
                                 resume=args.resume is not None, force=args.force,
                                 hooks=_hooks(run, progress, not args.no_report))
    return _finish(summary, run, progress) if primary else 0


def _prepare_new(args: argparse.Namespace) -> tuple[C.Config, Any, RunDir]:
    """A new run: the config, its experiment and a fresh run directory."""
    cfg, exp = experiments.load(args.config, args.overrides, args.seed)
    if args.out:
        run = RunDir.create(args.out, force=args.force)  # takes the lock
    else:  # a directory of its own, suffixed if the name is taken
        out = claim_default(Path("runs") / (
            f"{Path(str(args.config)).stem}-{time.strftime('%Y%m%d-%H%M%S')}"))
        run = RunDir.create(out, label="run directory")
    run.write_config(cfg)
    return cfg, exp, run


def _prepare_resume(args: argparse.Namespace) -> tuple[C.Config, Any, RunDir]:
    """``train --resume RUN_DIR [CONFIG]``: the checked config and its run dir (a
    run that stopped before its first checkpoint starts over)."""
    if args.out is not None:
        raise C.ConfigError("--out: not used with --resume (the run dir is RUN_DIR)")
    run = RunDir.open(args.resume)  # takes the lock
    saved, _ = experiments.load(run.file("config.toml"))
    cfg, exp = experiments.load(
        args.config or run.file("config.toml"), args.overrides, args.seed
    )
    if cfg["task"] != saved["task"]:
        raise C.ConfigError(
            f"--resume {run.path}: it holds a {saved['task']} run, this config is "
            f"for {cfg['task']}; a resume cannot change the task (start a new run, "
            "with --force to replace this one)")
    changed = C.diff_keys(saved, cfg)
    if changed and not args.force:
        raise C.ConfigError(
            f"--resume {run.path}: config differs from the run's saved config in: "
            f"{', '.join(changed)}; pass --force to resume with it anyway"
        )
    return cfg, exp, run


def _prepare_shared(args: argparse.Namespace, prepare: Any
                    ) -> tuple[C.Config, Any, RunDir]:
    """Process 0 prepares the run (config, run directory); the other processes
    get its resolved config, so they need no file of the run."""
    if distributed.is_primary():
        try:
            cfg, exp, run = prepare(args)
        except C.ConfigError:
            distributed.share_text(None)  # the others stop too
            distributed.shutdown()  # once they have left: no fatal error on theirs
            raise
        distributed.share_text(f"{run.path}\n{C.to_toml(cfg)}")
        return cfg, exp, run
    text = distributed.share_text(None)
    if text is None:
        distributed.shutdown()
        raise SystemExit(2)  # process 0 reports the error
    path, _, toml = text.partition("\n")
    cfg, exp = experiments.load_text(toml)
    return cfg, exp, RunDir(Path(path))


@contextlib.contextmanager
def _resume_hint(run: RunDir) -> Iterator[None]:
    """A Ctrl-C outside the loop's own handling (while compiling, or a second
    one during a save) says how to continue."""
    try:
        with RememberedInterrupt():
            yield
    except Interrupted:
        raise
    except KeyboardInterrupt:
        RememberedInterrupt.delivered()
        raise KeyboardInterrupt(
            f"interrupted; continue with: neatq train --resume {run.path} (from "
            "the last checkpoint saved, or from the start if there is none)"
        ) from None


def _finish(summary: dict, run: RunDir, progress: Progress) -> int:
    """Print the summary's headline numbers as one JSON line."""
    headline = {k: v for k, v in summary.items() if not isinstance(v, dict | list)}
    print(dumps(headline))
    from neatq_jax.experiments.artefacts import summary_notes  # JAX-heavy import

    for note in summary_notes(summary):
        progress.message(f"neatq: {note}")
    progress.message(f"neatq: wrote {run.file('summary.json')}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    """``neatq evaluate RUN_DIR``: reads the run (shared lock: a live run is
    refused), writes nothing but ``--out FILE``."""
    path = Path(args.run_dir)
    if not (path / "config.toml").is_file():
        raise C.ConfigError(f"{path}: not a run directory (no config.toml)")
    if args.perturb is not None and args.perturb < 1:
        raise C.ConfigError(f"--perturb: must be >= 1, got {args.perturb}")
    if not args.perturb_scale > 0:  # NaN too
        raise C.ConfigError(f"--perturb-scale: must be > 0, got {args.perturb_scale}")
    out = file_target(args.out) if args.out else None
    with runlock.reading(path, "evaluate"):
        run = RunDir(path)
        with resources.without_memory_check():  # judged here, maybe trained bigger
            cfg, exp = experiments.load(run.file("config.toml"))
        if args.perturb is not None and not exp.neatq:
            raise C.ConfigError(f"--perturb: only for NEAT+Q runs, not {cfg['task']}")
        if args.perturb_scale != 1.0 and not exp.neatq:
            raise C.ConfigError("--perturb-scale: only for NEAT+Q runs, not "
                                f"{cfg['task']}")
        if args.perturb is not None:
            resources.check_perturb(cfg["neat"]["n_max"], args.perturb)
        result = exp.evaluate(run, cfg, args.perturb or 100, args.perturb_scale)
    print(dumps(result))
    if out is not None:
        write_atomic(out, (dumps(result) + "\n").encode())
    return 0


def _launch(args: argparse.Namespace, argv: list[str] | None) -> int:
    """``train --processes N``: start N local processes of one run."""
    if not 1 <= args.processes <= distributed.MAX_PROCESSES:
        raise C.ConfigError(f"--processes: must be in [1, {distributed.MAX_PROCESSES}]"
                            f", got {args.processes}")
    if distributed.settings() is not None:
        raise C.ConfigError(f"--processes: not with {distributed.ENV_COORDINATOR} set "
                            "(this process is already one of a run)")
    argv = list(sys.argv[1:] if argv is None else argv)
    rest, skip = [], False
    for item in argv:  # the same command, without --processes
        if skip:
            skip = False
        elif item == "--processes":
            skip = True
        elif not item.startswith("--processes="):
            rest.append(item)
    return distributed.launch_local(rest, args.processes)


def _config(args: argparse.Namespace) -> int:
    """``neatq config NAME``: the whole resolved config, every field documented."""
    if args.list or not args.name:
        for name, path in sorted(experiments.packaged_configs().items()):
            first = path.read_text().splitlines()[:1]
            print(f"{name:28s} {first[0].lstrip('# ') if first else ''}")
        return 0
    with resources.without_memory_check():  # printed, not run
        cfg, exp = experiments.load(args.name)
    print(C.to_documented_toml(cfg, exp.schema), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``neatq`` console script; returns the exit code."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "bench":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    # orbax logs failures as multi-line tracebacks, asyncio its unretrieved
    # futures; neatq reports every failure in one line.
    for name in ("absl", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    managers = checkpoint.managers_opened()
    try:
        if args.command == "train" and args.processes != 1:
            return _launch(args, argv)
        distributed.follow_launcher()
        if distributed.initialize():
            if args.command != "train":
                raise C.ConfigError(f"{args.command}: only train runs as several "
                                    "processes")
            distributed.native_stdout_to_stderr()
        if args.command == "train":
            return _train(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "bench":
            return _bench(extra)
        if args.command == "config":
            return _config(args)
        if args.command == "report":
            return _report(args)
        for name in [*sorted(experiments.BUILTIN), *experiments.TASK_FORMS]:
            print(name)
        return 0
    except C.ConfigError as err:
        _settle(managers)
        print(f"neatq: error: {_one_line(err)}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt as err:  # checkpoint.Interrupted is one, too
        _settle(managers)
        if not distributed.secondary():  # process 0 speaks for the run
            print(f"neatq: {_one_line(err) or 'interrupted'}", file=sys.stderr,
                  flush=True)
        return getattr(err, "exit_code", 130)


def _one_line(err: BaseException) -> str:
    """An error's message on one line."""
    return " ".join(str(err).split())


def _settle(managers: int) -> None:
    """Finalise what a failed save or restore left behind (orbax's coroutines and
    futures) while their complaints are silenced, so that the one-line error is
    the last thing on stderr. Only if this command opened a checkpoint manager
    (``managers`` is the count before it): a full collection takes a good part
    of a second in a process that holds many compiled programs (a test session,
    a notebook), and a bad config or a damaged artefact leaves nothing to settle."""
    if checkpoint.managers_opened() == managers:
        return
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _info: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gc.collect()
    finally:
        sys.unraisablehook = hook


def enable_compilation_cache() -> str | None:
    """Keep compiled programs between runs; returns the cache directory or None.

    ``NEATQ_CACHE_DIR`` (default ``$XDG_CACHE_HOME/neatq_jax/xla``, i.e.
    ``~/.cache/neatq_jax/xla``) holds JAX's persistent compilation cache, so a
    second run of a config skips most of its ~10 s of compiling. An empty
    ``NEATQ_CACHE_DIR`` turns it off; a ``JAX_COMPILATION_CACHE_DIR`` of the user's
    own is left alone. An unwritable directory just means no cache.
    """
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return os.environ["JAX_COMPILATION_CACHE_DIR"] or None
    path = os.environ.get("NEATQ_CACHE_DIR")
    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
            os.path.expanduser("~"), ".cache"
        )
        path = os.path.join(base, "neatq_jax", "xla")
    if not path:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def quiet_closed_loops(hook: Callable[[Any], None]) -> Callable[[Any], None]:
    """``hook`` without the "Event loop is closed" RuntimeErrors that orbax's
    storage callbacks raise when they arrive after a failed save has closed its
    event loop (the failure itself is reported in one line)."""

    def quiet(unraisable: Any) -> None:
        err = unraisable.exc_value
        if not (isinstance(err, RuntimeError) and str(err) == "Event loop is closed"):
            hook(unraisable)

    return quiet


def console_main() -> None:
    """The ``neatq`` console script: :func:`main` with the compilation cache on.

    After a failure's one line (exit 2, 130 or 143) the process ends at once,
    without the interpreter's teardown: a compile or a save that the failure
    abandoned may still run in a background thread, and tearing the interpreter
    down around it prints orbax's and asyncio's complaints or crashes (SIGSEGV
    after a Ctrl-C while compiling). Everything the run wrote is on disk by then
    (atomic renames, fsync), and the kernel drops the run directory's lock.
    """
    # A compilation-cache entry that cannot be written (a full disk) or read
    # just means compiling again; JAX warns about each.
    warnings.filterwarnings("ignore", message=".*persistent compilation cache",
                            category=UserWarning)
    sys.unraisablehook = quiet_closed_loops(sys.unraisablehook)
    enable_compilation_cache()
    code = main()
    if code:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console_main()

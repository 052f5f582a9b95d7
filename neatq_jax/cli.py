"""The ``neatq`` command line: ``neatq train``, ``evaluate``, ``tasks``, ``bench``.

User mistakes (bad configs, overrides, run directories, missing checkpoints)
print one line ``neatq: error: ...`` and exit 2. During training, SIGINT/SIGTERM
save a checkpoint and exit 130/143 with the ``neatq train --resume`` line to
continue; a second Ctrl-C aborts at once (exit 130, earlier checkpoints kept).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

# _host_devices must load before JAX does: it sets XLA_FLAGS (one host device/core).
from neatq_jax import __version__, _host_devices, experiments  # noqa: F401

# isort: split
import jax

from neatq_jax import config as C
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir, dumps


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="neatq",
        description="NEAT+Q and the 2007 torso-biped thesis experiments in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"neatq {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
        help="path to a TOML config, e.g. configs/*.toml (optional with --resume: "
        "then RUN_DIR/config.toml is used)",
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

    evaluate = sub.add_parser(
        "evaluate",
        help="re-run the evaluation of a finished run",
        description="Re-run the evaluation of a run directory's saved solution "
        "(tabular: the greedy rollouts; NEAT+Q: the greedy rollout and 100 frozen "
        "ε-greedy replays) and print its metrics as JSON.",
    )
    evaluate.add_argument("run_dir", help="a run directory written by `neatq train`")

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
        help="time the thesis workloads vs the thesis and same-machine peers",
        description="Run benchmarks/vs_thesis.py of a source checkout with the "
        "remaining arguments, e.g. `neatq bench --quick`.",
    )
    return parser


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


def _train(args: argparse.Namespace) -> int:
    if args.seed is not None and args.seed < 0:
        raise C.ConfigError(f"--seed: must be >= 0, got {args.seed}")
    if args.resume is not None:
        return _resume(args)
    if args.config is None:
        raise C.ConfigError("train: give a CONFIG file, or --resume RUN_DIR")
    cfg, module = experiments.load(args.config, args.overrides, args.seed)
    out = (
        args.out
        or Path("runs") / f"{Path(args.config).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    run = RunDir.create(out, force=args.force)
    run.write_config(cfg)
    progress = Progress(quiet=args.quiet)
    progress.message(
        f"neatq: task {cfg['task']}, seed {cfg['seed']}, run dir {run.path}"
    )
    return _finish(module.train(cfg, run, progress), run, progress)


def _resume(args: argparse.Namespace) -> int:
    """``train --resume RUN_DIR [CONFIG]``: check the config, then continue."""
    from neatq_jax.checkpoint import CheckpointError, checkpoint_steps  # jax: lazy

    if args.out is not None:
        raise C.ConfigError("--out: not used with --resume (the run dir is RUN_DIR)")
    run = RunDir.open(args.resume)
    if not checkpoint_steps(run.path):
        raise CheckpointError(
            f"--resume {run.path}: no checkpoint in it; start the run again "
            "without --resume"
        )
    saved, _ = experiments.load(run.file("config.toml"))
    cfg, module = experiments.load(
        args.config or run.file("config.toml"), args.overrides, args.seed
    )
    if not getattr(module, "RESUMABLE", False):
        raise C.ConfigError(f"task {cfg['task']!r} does not support --resume yet")
    changed = C.diff_keys(saved, cfg)
    if changed and not args.force:
        raise C.ConfigError(
            f"--resume {run.path}: config differs from the run's saved config in: "
            f"{', '.join(changed)}; pass --force to resume with it anyway"
        )
    progress = Progress(quiet=args.quiet)
    progress.message(
        f"neatq: task {cfg['task']}, seed {cfg['seed']}, resuming run dir {run.path}"
    )
    summary = module.train(cfg, run, progress, resume=True, force=args.force)
    return _finish(summary, run, progress)


def _finish(summary: dict, run: RunDir, progress: Progress) -> int:
    """Print the summary's headline numbers as one JSON line."""
    headline = {k: v for k, v in summary.items() if not isinstance(v, dict | list)}
    print(dumps(headline))
    progress.message(f"neatq: wrote {run.file('summary.json')}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    path = Path(args.run_dir)
    if not (path / "config.toml").is_file():
        raise C.ConfigError(f"{path}: not a run directory (no config.toml)")
    run = RunDir(path)
    cfg = run.read_config()
    module = experiments.module_for(cfg.get("task"))
    if not hasattr(module, "evaluate"):
        raise C.ConfigError(f"task {cfg['task']!r} has no separate evaluation")
    print(dumps(module.evaluate(run)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``neatq`` console script; returns the exit code."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "bench":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    # orbax logs failures as multi-line tracebacks; neatq reports them in one line.
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    try:
        if args.command == "train":
            return _train(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "bench":
            return _bench(extra)
        for name in sorted(experiments.TASKS):
            print(name)
        return 0
    except C.ConfigError as err:
        print(f"neatq: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # checkpoint.Interrupted is one, too
        print(f"neatq: {str(err) or 'interrupted'}", file=sys.stderr)
        return getattr(err, "exit_code", 130)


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


def console_main() -> None:
    """The ``neatq`` console script: :func:`main` with the compilation cache on."""
    enable_compilation_cache()
    sys.exit(main())


if __name__ == "__main__":
    console_main()

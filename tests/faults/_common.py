"""Helpers of the fault-injection tests: the CLI in-process, its outcome, and
the one-line-error contract (docs/guarantees.md)."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

from neatq_jax import cli

ROOT = Path(__file__).resolve().parents[2]
SMOKE_XOR = ROOT / "configs" / "smoke_xor.toml"
SMOKE_QTABLE = ROOT / "configs" / "smoke_qtable.toml"
SMOKE_NEATQ = ROOT / "configs" / "smoke_pendulum_neatq.toml"
WALKER = ROOT / "configs" / "walker_neatq.toml"
SOLVES = ("--set", "neatq.target_return=0.35")  # a clean 4-step toy episode passes
BIG_STEPS = ("--set", "neatq.learning_rate=1e4")  # finite, but far past ±8
QTABLE_TINY = ("--set", "qlearning.episodes=4", "--set", "qlearning.chunk_episodes=2")
# What must never reach stderr: tracebacks and the background noise of orbax,
# asyncio and the warnings module.
NOISE = re.compile(r"Traceback|Event loop is closed|Future exception|never awaited|"
                   r"Warning:|^E\d{4} |^W\d{4} ", re.MULTILINE)


class Outcome(NamedTuple):
    """Exit code, stdout and stderr of one command."""

    code: int
    out: str
    err: str


def _no_report(argv: list[str]) -> list[str]:
    """``train`` without its closing report (the session's runs draw theirs)."""
    return argv + ["--no-report"] if argv[:1] == ["train"] else argv


def no_session_cache() -> dict[str, str]:
    """This process's environment without the session's compilation cache
    (conftest), for a ``neatq`` process that must manage or skip its own."""
    return {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}


def neatq(capsys, *argv: str | Path) -> Outcome:
    """``neatq ARGV`` in this process (``train`` with ``--no-report``)."""
    capsys.readouterr()
    code = cli.main(_no_report([str(a) for a in argv]))
    captured = capsys.readouterr()
    return Outcome(code, captured.out, captured.err)


def neatq_process(*argv: str | Path, env: dict | None = None,
                  timeout: float = 120) -> Outcome:
    """``neatq ARGV`` as a console-script process (its stderr, exactly;
    ``train`` with ``--no-report``)."""
    done = subprocess.run([sys.executable, "-m", "neatq_jax.cli",
                           *_no_report([str(a) for a in argv])],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})
    return Outcome(done.returncode, done.stdout, done.stderr)


def assert_one_line(result: Outcome, *needles: str, code: int = 2) -> None:
    """The contract of a failure: exit ``code``, one ``neatq: ...`` line on
    stderr that contains every needle, and no noise."""
    assert result.code == code, result
    assert result.err.count("\n") == 1 and result.err.startswith("neatq: "), result.err
    assert not NOISE.search(result.err), result.err
    for needle in needles:
        assert needle in result.err, (needle, result.err)


def assert_clean(result: Outcome) -> None:
    """A command that succeeded: exit 0, no traceback or noise on stderr."""
    assert result.code == 0, result.err
    assert not NOISE.search(result.err), result.err


def copy_run(src: Path, dest: Path) -> Path:
    """A copy of a run directory to damage, resume or overwrite."""
    shutil.copytree(src, dest)
    return dest


def snapshot(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` with its bytes (the lock file included)."""
    return {str(p.relative_to(path)): p.read_bytes()
            for p in sorted(path.rglob("*")) if p.is_file()}


def summary(run: Path) -> dict:
    """The run's summary.json."""
    return json.loads((run / "summary.json").read_text())


def records(run: Path) -> list[dict]:
    """The run's metrics.jsonl records."""
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def without(record: dict, fields) -> dict:
    """``record`` minus ``fields`` (the wall-time ones)."""
    return {k: v for k, v in record.items() if k not in fields}


def assert_same_run(got: Path, want: Path) -> None:
    """``got`` equals ``want`` but for the wall-time fields: summary, metrics,
    and every other artefact byte for byte."""
    wall = summary(want)["wall_time_fields"]
    assert without(summary(got), wall) == without(summary(want), wall)
    assert [without(r, wall) for r in records(got)] == [
        without(r, wall) for r in records(want)]
    for path in want.iterdir():
        if path.is_file() and path.name not in ("summary.json", "metrics.jsonl",
                                                ".neatq.lock"):
            assert (got / path.name).read_bytes() == path.read_bytes(), path.name

"""Checkpoint and resume of XOR runs (issue 6): kills across the solving generation.

Every run is a real ``neatq train`` subprocess of the smoke config with seed 19,
which solves XOR in generation 15, checkpointed every 2 generations. The runs
share a JAX persistent compilation cache (a temp dir), so only the reference
run pays the compile; the other sessions start in a few seconds.

SIGKILL at a generation boundary (checkpoint 4 complete), resume, SIGKILL in the
middle of the run (generation 7 written, not checkpointed), resume to the end:
from checkpoint 6 through the solving generation, so a resume that has to find
the solution is covered. SIGINT/SIGTERM and a finished run that lost its outputs
go through the same training loop and are tested on the tabular
(tests/test_checkpoint.py) and NEAT+Q (tests/test_checkpoint_neatq.py) programs.

Each resumed run must equal the uninterrupted reference: metrics.jsonl and
summary.json minus the wall-time fields, and solution.json byte for byte.
"""

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import pytest
from _resume import metrics as _metrics
from _resume import metrics_lines as _lines

from neatq_jax.checkpoint import checkpoint_steps
from neatq_jax.experiments import xor

ROOT = Path(__file__).resolve().parents[1]
GENS = 20
SOLVED_IN = 15  # seed 19 of the smoke config, with the earlier ±2.5 initial weights
CONFIG = [
    str(ROOT / "configs" / "smoke_xor.toml"),
    *("--seed", "19", "--set", f"xor.generations={GENS}"),
    *("--set", "neat.init_weight_range=2.5"),
    *("--set", "checkpoint.every=2"),
]
WALL = {"wall_time_s", "compile_time_s"}


class Stop(NamedTuple):
    """When (a predicate on the run dir) and how a session is stopped."""

    when: Callable[[Path], bool]
    signum: int


# The sessions after the reference: a new run, then --resume.
KILLS: list[Stop | None] = [
    # Checkpoint 4 is complete and generation 5 is about to start.
    Stop(lambda run: (run / "checkpoints" / "4").is_dir(), signal.SIGKILL),
    # Generation 7 is written but not checkpointed (every 2): mid-run.
    Stop(lambda run: _lines(run) >= 7, signal.SIGKILL),
    None,
]


class Session(NamedTuple):
    """One finished ``neatq train`` subprocess of a scenario."""

    returncode: int
    stderr: str
    lines_at_exit: int  # metrics.jsonl lines when it had exited
    steps: list[int]  # complete checkpoints after it exited


def _session(
    args: list[str], run: Path, log: Path, stop: Stop | None, env: dict[str, str]
) -> Session:
    """Run ``neatq train ARGS --quiet`` on ``run``, stopped as ``stop`` says."""
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", *args, "--quiet",
           "--no-report"]  # checkpoints are tested here, not the report
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=f, env=env)
    try:
        if stop is not None:
            end = time.monotonic() + 120
            while not stop.when(run):
                if proc.poll() is not None or time.monotonic() > end:
                    raise AssertionError(f"{log.name}: ended or hung before its stop")
                time.sleep(0.003)
            proc.send_signal(stop.signum)
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return Session(proc.returncode, log.read_text(), _lines(run), checkpoint_steps(run))


class Runs(NamedTuple):
    """Where the runs are, and the sessions of the killed run."""

    base: Path
    kills: list[Session]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    """The reference run, then the killed and resumed one."""
    base = tmp_path_factory.mktemp("xor_runs")
    env = dict(os.environ)  # with the session's compilation cache (conftest)
    reference, run = base / "reference", base / "kills"
    ref = _session([*CONFIG, "--out", str(reference)], reference,
                   base / "reference.log", None, env)  # fmt: skip
    assert ref.returncode == 0, ref.stderr
    sessions = []
    for i, stop in enumerate(KILLS):
        args = [*CONFIG, "--out", str(run)] if i == 0 else ["--resume", str(run)]
        sessions.append(_session(args, run, base / f"kills.{i}.log", stop, env))
    return Runs(base, sessions)


def _without(record: dict) -> dict:
    """``record`` minus its wall-time fields."""
    return {k: v for k, v in record.items() if k not in WALL}


def assert_same_run(got: Path, want: Path) -> None:
    """Everything but the wall-time fields equals the uninterrupted run."""
    summary = json.loads((want / "summary.json").read_text())
    assert set(summary["wall_time_fields"]) == WALL == set(xor.WALL_TIME_FIELDS)
    assert _without(json.loads((got / "summary.json").read_text())) == _without(summary)
    got_lines, want_lines = _metrics(got), _metrics(want)
    # Neither duplicated nor truncated.
    assert [r["generation"] for r in got_lines] == list(range(1, SOLVED_IN + 1))
    assert [_without(r) for r in got_lines] == [_without(r) for r in want_lines]
    walls = [r["wall_time_s"] for r in got_lines]
    assert walls == sorted(walls)  # earlier sessions' wall time carried over
    assert (got / "solution.json").read_bytes() == (want / "solution.json").read_bytes()
    assert checkpoint_steps(got)[-1] == SOLVED_IN  # the solving generation, saved


def test_reference_solves_with_checkpoints(runs):
    """The uninterrupted run solves in generation 15 and keeps 3 checkpoints."""
    reference = runs.base / "reference"
    summary = json.loads((reference / "summary.json").read_text())
    assert summary["solved"] and summary["generation_solved"] == SOLVED_IN
    assert summary["generations_run"] == SOLVED_IN
    assert checkpoint_steps(reference) == [12, 14, SOLVED_IN]  # every 2, keep 3


def test_sigkill_twice_then_resume_equals_uninterrupted(runs):
    """SIGKILL at a generation boundary, resume, SIGKILL mid-run, resume."""
    boundary, middle, last = runs.kills
    for killed in (boundary, middle):
        assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert boundary.steps[-1] == 4 and boundary.lines_at_exit < SOLVED_IN, boundary
    # Metrics lines past the newest checkpoint: the resume has to cut them.
    assert 6 <= middle.steps[-1] < middle.lines_at_exit < SOLVED_IN, middle
    assert last.returncode == 0, last.stderr
    assert "neatq: error" not in last.stderr
    assert_same_run(runs.base / "kills", runs.base / "reference")

"""Checkpoint and resume of NEAT+Q runs (issue 6): kill, signal, solved runs.

Every run is a real ``neatq train`` subprocess. They share the session's JAX
compilation cache (conftest), so at most the two reference runs pay the compile;
the stopped runs and the resumes start in a few seconds.

- pendulum: the smoke config for 5 generations (it does not solve). One run is
  killed with SIGKILL at a generation boundary, resumed, killed again in the
  middle of a generation and resumed to the end; another is stopped by SIGINT
  and resumed;
- walker: 1.2 s episodes, so seed 2 solves in generation 2 (two selection
  groups, on two host devices when the machine has two cores). Copies of the run
  are resumed with the checkpoints after generation 1 deleted (a kill then),
  and with the outputs of the finished run deleted.

Each resumed run must equal its uninterrupted reference: metrics.jsonl and
summary.json minus the wall-time fields, and the other artefacts byte for byte.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _resume import metrics as _metrics
from _resume import metrics_lines as _lines
from _shared_runs import PENDULUM_GENERATIONS, RUNS, shared_run

from neatq_jax import experiments
from neatq_jax import genome as G
from neatq_jax.checkpoint import Checkpointer, checkpoint_steps
from neatq_jax.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
GENS = PENDULUM_GENERATIONS
PENDULUM = RUNS["pendulum"]
WALKER_CUT = 1  # the walker copy resumed as if killed after this generation
OUTPUTS = ("summary.json", "solution.json", "trajectory.csv", "solving_episode.csv")
WALL = {"wall_time_s", "compile_time_s", "env_steps_per_s", "greedy_test_s", "neat_s",
        "evaluation_time_s"}


def _saved(step: int) -> Callable[[Path], bool]:
    """Predicate: checkpoint ``step`` of the run is complete."""
    return lambda run: (run / "checkpoints" / str(step)).is_dir()


def _tenth_of_a_generation(run: Path) -> float:
    """A tenth of the last generation's compiled call, in seconds (little enough
    that a loaded machine still stops the run before the generation's end)."""
    last = _metrics(run)[-1]
    return last["env_steps"] / last["env_steps_per_s"] / 10


class Stop(NamedTuple):
    """When (a predicate on the run dir) and how a session is stopped."""

    when: Callable[[Path], bool]
    signum: int
    delay: Callable[[Path], float] = lambda _run: 0.0  # seconds after ``when``


# The sessions of each scenario: a Stop, or None to run to the end. The first
# session of a pendulum scenario is a new run, the others are --resume.
SCENARIOS: dict[str, list[Stop | None]] = {
    "kills": [
        # Checkpoint 2 is complete and generation 3 is about to start.
        Stop(_saved(2), signal.SIGKILL),
        # A tenth into generation 4 (after the resume from checkpoint 2).
        Stop(_saved(3), signal.SIGKILL, _tenth_of_a_generation),
        None,
    ],
    "sigint": [Stop(lambda run: _lines(run) >= 2, signal.SIGINT), None],
    "walker_killed": [None],
    "walker_finished": [None],
}


class Session(NamedTuple):
    """One finished ``neatq train`` subprocess of a scenario."""

    returncode: int
    stderr: str
    lines_at_stop: int | None  # metrics.jsonl lines when the signal was sent
    steps: list[int]  # complete checkpoints after it exited


def _session(
    args: list[str], run: Path, log: Path, stop: Stop | None, env: dict[str, str]
) -> Session:
    """Run ``neatq train ARGS --quiet`` on ``run``, stopped as ``stop`` says."""
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", *args, "--quiet",
           "--no-report"]  # checkpoints are tested here, not the report
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=f, env=env)
    lines = None
    try:
        if stop is not None:
            end = time.monotonic() + 120
            while not stop.when(run):
                if proc.poll() is not None or time.monotonic() > end:
                    raise AssertionError(f"{log.name}: ended or hung before its stop")
                time.sleep(0.003)
            time.sleep(stop.delay(run))
            lines = _lines(run)
            proc.send_signal(stop.signum)
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return Session(proc.returncode, log.read_text(), lines, checkpoint_steps(run))


def _scenario(
    base: Path, name: str, config: list[str] | None, env: dict[str, str]
) -> list[Session]:
    """Run the sessions of ``SCENARIOS[name]`` on ``base/name`` one after another."""
    run, sessions = base / name, []
    for i, stop in enumerate(SCENARIOS[name]):
        args = [*config, "--out", str(run)] if config and i == 0 else []
        args = args or ["--resume", str(run)]
        sessions.append(_session(args, run, base / f"{name}.{i}.log", stop, env))
    return sessions


def _cut_walker(reference: Path, dest: Path, keep_step: int | None) -> None:
    """A copy of the solved walker run, as a kill after ``keep_step`` leaves it.

    Checkpoints after ``keep_step`` and every output file are deleted; with
    ``keep_step`` None only the outputs (a finished run that lost them).
    """
    shutil.copytree(reference, dest)
    for step in checkpoint_steps(dest):
        if keep_step is not None and step > keep_step:
            shutil.rmtree(dest / "checkpoints" / str(step))
    for name in OUTPUTS:
        (dest / name).unlink()


class Runs(NamedTuple):
    """Where the runs are, and the sessions of every scenario."""

    base: Path
    sessions: dict[str, list[Session]]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    """The two reference runs (shared with tests/report/), then every scenario,
    concurrently (2 cores)."""
    base = tmp_path_factory.mktemp("neatq_runs")
    env = dict(os.environ)  # with the session's compilation cache (conftest)
    with ThreadPoolExecutor(4) as pool:
        refs = {name: pool.submit(shared_run, tmp_path_factory, name)
                for name in ("pendulum", "walker")}
        for name, future in refs.items():
            shutil.copytree(future.result(), base / name)
        _cut_walker(base / "walker", base / "walker_killed", WALKER_CUT)
        _cut_walker(base / "walker", base / "walker_finished", None)
        futures = {
            name: pool.submit(
                _scenario, base, name, None if "walker" in name else PENDULUM, env
            )
            for name in SCENARIOS
        }
        return Runs(base, {name: f.result() for name, f in futures.items()})


def _without(record: dict) -> dict:
    """``record`` minus its wall-time fields."""
    return {k: v for k, v in record.items() if k not in WALL}


def assert_same_run(got: Path, want: Path, generations: int) -> None:
    """Everything but the wall-time fields equals the uninterrupted run."""
    summary = json.loads((want / "summary.json").read_text())
    assert set(summary["wall_time_fields"]) == WALL
    assert _without(json.loads((got / "summary.json").read_text())) == _without(summary)
    got_lines, want_lines = _metrics(got), _metrics(want)
    # Neither duplicated nor truncated.
    assert [r["generation"] for r in got_lines] == list(range(1, generations + 1))
    assert [_without(r) for r in got_lines] == [_without(r) for r in want_lines]
    walls = [r["wall_time_s"] for r in got_lines]
    assert walls == sorted(walls)  # earlier sessions' wall time carried over
    for name in sorted(p.name for p in want.iterdir() if p.suffix in (".csv", ".json")):
        if name != "summary.json":
            assert (got / name).read_bytes() == (want / name).read_bytes(), name


def test_sigkill_twice_then_resume_equals_uninterrupted(runs):
    """SIGKILL at a generation boundary, resume, SIGKILL mid-generation, resume."""
    boundary, middle, last = runs.sessions["kills"]
    for killed in (boundary, middle):
        assert killed.returncode == -signal.SIGKILL, killed.stderr
    # Killed right after checkpoint 2, before generation 3 finished.
    assert boundary.lines_at_stop == 2 and boundary.steps[-1] == 2, boundary
    # Killed after checkpoint 3, during generation 4 or (on a loaded machine)
    # between its metrics line and its checkpoint: both resume from 3.
    assert middle.lines_at_stop in (3, 4) and middle.steps[-1] == 3, middle
    assert last.returncode == 0, last.stderr
    assert "neatq: error" not in last.stderr
    assert_same_run(runs.base / "kills", runs.base / "pendulum", GENS)
    summary = json.loads((runs.base / "pendulum" / "summary.json").read_text())
    assert not summary["solved"] and summary["generations_run"] == GENS


def test_sigint_saves_a_checkpoint_exits_130_and_resume_completes(runs):
    """SIGINT saves the last complete generation, exits 130, and resumes."""
    stopped, resumed = runs.sessions["sigint"]
    run = runs.base / "sigint"
    assert stopped.returncode == 130, stopped.stderr
    last = stopped.stderr.strip().splitlines()[-1]
    stopped_at = stopped.steps[-1]
    assert 2 <= stopped_at < GENS
    assert last == (
        f"neatq: stopped by SIGINT after {stopped_at}/{GENS} generations; checkpoint "
        f"saved; continue with: neatq train --resume {run}"
    )
    assert resumed.returncode == 0, resumed.stderr
    assert_same_run(run, runs.base / "pendulum", GENS)


@pytest.mark.parametrize("name", ["walker_killed", "walker_finished"])
def test_resume_of_a_solving_run_rewrites_its_solution(runs, name):
    """Resumed before or after the solving generation: the same solution files."""
    (resumed,) = runs.sessions[name]
    assert resumed.returncode == 0, resumed.stderr
    reference = runs.base / "walker"
    summary = json.loads((reference / "summary.json").read_text())
    solved_in = summary["generation_solved"]
    assert summary["solved"] and solved_in > WALKER_CUT  # 2 with this engine
    assert checkpoint_steps(reference)[-1] == solved_in
    assert_same_run(runs.base / name, reference, solved_in)
    for output in OUTPUTS:
        assert (runs.base / name / output).is_file(), output
    if name == "walker_finished":  # no training this session: the run's own times
        got = json.loads((runs.base / name / "summary.json").read_text())
        for field in ("wall_time_s", "compile_time_s"):
            assert 0 < got[field] <= summary[field], field


# --- the trainer state ---------------------------------------------------------


def _random_like(template, seed: int):
    """``template`` (abstract) with every leaf random over its dtype's range."""
    rng = np.random.default_rng(seed)

    def leaf(x):
        """One random leaf of ``x``'s shape and dtype."""
        dtype = np.dtype(x.dtype)
        if dtype == np.bool_:
            return rng.integers(0, 2, x.shape).astype(bool)
        if np.issubdtype(dtype, np.integer):
            info = np.iinfo(dtype)
            return rng.integers(info.min, info.max, x.shape, dtype=dtype, endpoint=True)
        return rng.normal(size=x.shape).astype(dtype)

    return jax.tree.map(leaf, template)


def _trainer_state(seed: int, run: RunDir) -> dict:
    """A random trainer state laid out as the NEAT+Q program lays it out."""
    cfg, exp = experiments.load(ROOT / "configs" / "smoke_pendulum_neatq.toml")
    state = exp.program(cfg, run).initial_state()
    state["neat"] = jax.tree.map(jnp.asarray, _random_like(state["neat"], seed))
    state["totals"] = {k: np.asarray(2**40 + seed, np.int64) for k in state["totals"]}
    state["solution"] = _random_like(state["solution"], seed + 1)
    state["best"] = _random_like(state["best"], seed + 2)
    return state


def test_save_restore_round_trips_a_trainer_state_exactly(tmp_path):
    """The whole NeatState (int32, uint32 key data, bool, f32), int64 totals."""
    run = RunDir.create(tmp_path / "run")
    cfg = {"task": "t", "checkpoint": {"keep": 2, "every": 1}}
    want = _trainer_state(1, run)
    assert isinstance(want["neat"], G.NeatState)
    with Checkpointer(run, cfg) as ckpt:
        ckpt.save(3, want, wall_time_s=2.5)
    with Checkpointer(run, cfg) as ckpt:
        got = ckpt.restore_latest(_trainer_state(2, run))  # other values
    assert got.step == 3 and got.metadata["wall_time_s"] == 2.5
    assert isinstance(got.state["neat"], G.NeatState)
    assert isinstance(got.state["neat"].species, type(want["neat"].species))
    assert jax.tree.structure(got.state) == jax.tree.structure(want)
    leaves = jax.tree_util.tree_leaves_with_path(want)
    for (path, w), g in zip(leaves, jax.tree.leaves(got.state), strict=True):
        where = jax.tree_util.keystr(path)
        assert type(g) is type(w), where  # numpy stays numpy, jax stays jax
        assert g.dtype == w.dtype and g.shape == w.shape, where
        assert np.array_equal(np.asarray(g), np.asarray(w)), where
    assert got.state["neat"].key.dtype == jnp.uint32
    assert got.state["totals"]["env_steps"] == 2**40 + 1

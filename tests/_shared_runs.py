"""``neatq train`` subprocess runs that several test files use, trained once per
session by whichever xdist worker asks first: the others wait on a file lock,
then read the same run directory (which they must copy before changing).

The walker and pendulum runs are the references of tests/test_checkpoint_neatq.py
and the NEAT+Q runs of tests/report/; the pendulum run is also the one-process
reference of tests/test_distributed.py. Trained by each, they cost the session a
cold compile each time, often at the same time on the two workers.
"""

import fcntl
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
TESTS = ROOT / "tests"
PENDULUM_GENERATIONS = 5
RUNS = {
    # Seed 2 solves in generation 2 (1.2 s episodes; two selection groups).
    "walker": [str(CONFIGS / "walker_neatq.toml"),
               *("--set", "neatq.success=online"),  # the thesis' criterion
               *("--set", "neat.pop_size=16"),
               *("--set", "neatq.episodes_per_individual=2"),
               *("--set", "neatq.lanes=8", "--set", "neatq.generations=6"),
               *("--set", "walker.episode_seconds=1.2"), *("--seed", "2")],
    # 5 generations of ≈0.3 s; it does not solve. Two selection groups, so that
    # tests/test_distributed.py runs it as two processes.
    "pendulum": [str(CONFIGS / "smoke_pendulum_neatq.toml"),
                 *("--set", f"neatq.generations={PENDULUM_GENERATIONS}"),
                 *("--set", "neatq.groups=2"),
                 *("--set", "neatq.episodes_per_individual=8")],
}


def train(args: list[str], out: Path) -> Path:
    """``neatq train ARGS --out OUT --quiet``, with the train-time report, in a
    subprocess run from OUT's parent with tests/ importable (for the user tasks
    of tests/report/) and the session's compilation cache (tests/conftest.py)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(TESTS), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", *args, "--out", str(out),
           "--quiet"]
    done = subprocess.run(cmd, cwd=out.parent, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "warning" not in done.stderr, done.stderr
    return out


def _session_dir(factory: pytest.TempPathFactory) -> Path:
    """A directory of this session that every xdist worker sees."""
    base = factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the session's folder above each worker's
    path = base / "shared-runs"
    path.mkdir(exist_ok=True)
    return path


def shared_run(factory: pytest.TempPathFactory, name: str) -> Path:
    """The run ``RUNS[name]``, trained by the first caller of the session."""
    root = _session_dir(factory)
    out, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)  # an earlier caller failed
            train(RUNS[name], out)
            done.touch()
    return out

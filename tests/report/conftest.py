"""Tiny real runs of every kind, trained once per session by ``neatq train``
(so each report is the one the train-time hook wrote), shared by the report tests.

The NEAT+Q runs are subprocesses on the session's compilation cache (conftest),
with the walker and pendulum configs of tests/test_checkpoint_neatq.py, so a
session compiles each at most once; they train concurrently. The tabular and XOR runs
are in-process and reuse programs other tests compile.
"""

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from neatq_jax import cli

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
TESTS = ROOT / "tests"
TOY = """task = "report._toy:REACH"
seed = 0
[neat]
pop_size = 10
[neatq]
generations = 2
episodes_per_individual = 2
lanes = 10
"""
NEATQ_RUNS = {
    # As tests/test_checkpoint_neatq.py: seed 2 solves in generation 2.
    "walker": [str(CONFIGS / "walker_neatq.toml"),
               *("--set", "neatq.success=online"),  # the thesis' criterion
               *("--set", "neat.pop_size=16"),
               *("--set", "neatq.episodes_per_individual=2"),
               *("--set", "neatq.lanes=8", "--set", "neatq.generations=6"),
               *("--set", "walker.episode_seconds=1.2"), *("--seed", "2")],
    "pendulum": [str(CONFIGS / "smoke_pendulum_neatq.toml"),
                 *("--set", "neatq.generations=5"),
                 *("--set", "neatq.episodes_per_individual=8")],
    "generic": ["toy.toml"],  # a user's task (tests/report/_toy.py), solves in gen 1
}
IN_PROCESS = {
    "tabular": [str(CONFIGS / "smoke_qtable.toml"), "--set", "qlearning.episodes=300",
                "--set", "qlearning.chunk_episodes=150"],
    "xor": [str(CONFIGS / "smoke_xor.toml")],
}


def _subprocess_train(args: list[str], out: Path, env: dict[str, str]) -> Path:
    """``neatq train ARGS --out OUT --quiet`` in a subprocess run from tests/ (so
    ``report._toy`` imports), with the train-time report."""
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", *args, "--out", str(out),
           "--quiet"]
    done = subprocess.run(cmd, cwd=out.parent, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "warning" not in done.stderr, done.stderr
    return out


@pytest.fixture(scope="session")
def neatq_runs(tmp_path_factory) -> dict[str, Path]:
    """Walker, pendulum and user-task NEAT+Q runs, trained concurrently."""
    base = tmp_path_factory.mktemp("neatq_report_runs")
    (base / "toy.toml").write_text(TOY)
    env = dict(os.environ,  # with the session's compilation cache (conftest)
               PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH",
                                                                      "")]))
    with ThreadPoolExecutor(len(NEATQ_RUNS)) as pool:
        futures = {kind: pool.submit(_subprocess_train, args, base / kind, env)
                   for kind, args in NEATQ_RUNS.items()}
        return {kind: f.result() for kind, f in futures.items()}


@pytest.fixture(scope="session")
def local_runs(tmp_path_factory):
    """Kind → an in-process run directory ("tabular", "xor"), trained on first
    use; ``local_runs(kind, seed)`` gives another seed's run."""
    made: dict[tuple[str, int], Path] = {}

    def get(kind: str, seed: int = 0) -> Path:
        if (kind, seed) not in made:
            out = tmp_path_factory.mktemp(f"{kind}{seed}") / f"seed{seed}"
            argv = ["train", *IN_PROCESS[kind], "--seed", str(seed), "--out",
                    str(out), "--quiet"]
            assert cli.main(argv) == 0
            made[kind, seed] = out
        return made[kind, seed]

    return get


@pytest.fixture
def run_dir(request, local_runs):
    """Kind → its run directory, whichever way it is trained (NEAT+Q kinds start
    the subprocess runs only when a test asks for one)."""
    def get(kind: str) -> Path:
        if kind in NEATQ_RUNS:
            return request.getfixturevalue("neatq_runs")[kind]
        return local_runs(kind)

    return get

"""Tiny real runs of every kind, trained once per session by ``neatq train``
(so each report is the one the train-time hook wrote), shared by the report tests.

The walker and pendulum NEAT+Q runs are tests/_shared_runs.py's, which
tests/test_checkpoint_neatq.py uses as its references; they and the user-task
run are subprocesses on the session's compilation cache (conftest) and train
concurrently. The tabular and XOR runs are in-process and reuse programs other
tests compile.
"""

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from _shared_runs import RUNS, shared_run, train

from neatq_jax import cli

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
TOY = """task = "report._toy:REACH"
seed = 0
[neat]
pop_size = 10
[neatq]
generations = 2
episodes_per_individual = 2
lanes = 10
"""
NEATQ_RUNS = (*RUNS, "generic")  # generic: a user's task
IN_PROCESS = {
    "tabular": [str(CONFIGS / "smoke_qtable.toml"), "--set", "qlearning.episodes=300",
                "--set", "qlearning.chunk_episodes=150"],
    "xor": [str(CONFIGS / "smoke_xor.toml")],
}


@pytest.fixture(scope="session")
def neatq_runs(tmp_path_factory) -> dict[str, Path]:
    """Walker, pendulum and user-task NEAT+Q runs, trained concurrently (the
    user's task, tests/report/_toy.py, solves in generation 1)."""
    base = tmp_path_factory.mktemp("neatq_report_runs")
    (base / "toy.toml").write_text(TOY)
    with ThreadPoolExecutor(len(NEATQ_RUNS)) as pool:
        futures = {kind: pool.submit(shared_run, tmp_path_factory, kind)
                   for kind in RUNS}
        futures["generic"] = pool.submit(train, ["toy.toml"], base / "generic")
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

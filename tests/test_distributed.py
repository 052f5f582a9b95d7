"""One run as two local processes (jax.distributed over gloo) equals one process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _shared_runs import PENDULUM_GENERATIONS, RUNS, shared_run

from neatq_jax import config as C
from neatq_jax import distributed

PENDULUM = RUNS["pendulum"]  # two selection groups, one per process below
GENS = PENDULUM_GENERATIONS


def _train(*args: str) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "neatq_jax.cli", "train", *args,
                           "--quiet", "--no-report"], capture_output=True,
                          text=True, timeout=400,
                          env={**os.environ, "NEATQ_HOST_DEVICES": "2"})
    assert done.returncode == 0, done.stderr
    return done


def _records(run: Path) -> tuple[dict, list[dict]]:
    summary = json.loads((run / "summary.json").read_text())
    wall = set(summary["wall_time_fields"]) | {"wall_time_fields"}

    def strip(d):
        return {k: v for k, v in d.items() if k not in wall}

    lines = [strip(json.loads(x)) for x in (run / "metrics.jsonl").read_text()
             .splitlines()]
    return strip(summary), lines


def test_two_processes_and_their_resume_equal_one_process(tmp_path_factory):
    one = shared_run(tmp_path_factory, "pendulum")  # one process
    two = tmp_path_factory.mktemp("distributed") / "two"
    _train(*PENDULUM, "--set", "neatq.generations=1", "--out", str(two),
           "--processes", "2")
    # Resumed, still as two processes: only process 0 has the run directory.
    _train("--resume", str(two), "--force", "--set", f"neatq.generations={GENS}",
           "--processes", "2")
    got, want = _records(two), _records(one)
    assert want[0]["generations_run"] == GENS and len(want[1]) == GENS
    assert got == want
    assert (two / "solution.json").read_bytes() == (one / "solution.json").read_bytes()


@pytest.mark.parametrize("env, needle", [
    ({"NEATQ_COORDINATOR": "localhost:1", "NEATQ_NUM_PROCESSES": "x"},
     "must be integers"),
    ({"NEATQ_COORDINATOR": "localhost:1", "NEATQ_NUM_PROCESSES": "2",
      "NEATQ_PROCESS_ID": "2"}, "0 <= id < processes"),
    ({"NEATQ_COORDINATOR": "nohost", "NEATQ_NUM_PROCESSES": "2",
      "NEATQ_PROCESS_ID": "0"}, "expected host:port"),
])
def test_bad_distributed_settings_are_one_line_errors(monkeypatch, env, needle):
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(C.ConfigError, match=needle):
        distributed.settings()

"""One run as two local processes (jax.distributed over gloo) equals one process."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import pytest
from _shared_runs import PENDULUM_GENERATIONS, RUNS, shared_run

from neatq_jax import config as C
from neatq_jax import distributed
from neatq_jax.devices import _share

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
    done = _train(*PENDULUM, "--set", "neatq.generations=1", "--out", str(two),
                  "--processes", "2")
    # stdout holds the summary's JSON line alone: gloo's "[Gloo] Rank 0 is
    # connected ..." line, which it prints there as it connects, is kept off.
    assert len(done.stdout.splitlines()) == 1, done.stdout
    assert json.loads(done.stdout)["generations_run"] == 1
    assert "[Gloo]" not in done.stderr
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


def test_a_multi_process_run_keeps_collectives_free_of_call_site_tracebacks(
        monkeypatch):
    # On jax 0.12 processes that reach one collective from different lines hung in
    # it while the whole traceback went into the program's locations.
    joined = []
    monkeypatch.setenv("NEATQ_COORDINATOR", "localhost:1")
    monkeypatch.setenv("NEATQ_NUM_PROCESSES", "2")
    monkeypatch.setenv("NEATQ_PROCESS_ID", "1")
    monkeypatch.setattr(jax.distributed, "initialize", lambda *a: joined.append(a))
    before = (jax.config.jax_include_full_tracebacks_in_locations,
              jax.config.jax_cpu_collectives_implementation)
    try:
        assert distributed.initialize()
        assert joined == [("localhost:1", 2, 1)]
        assert jax.config.jax_include_full_tracebacks_in_locations is False
        assert jax.config.jax_cpu_collectives_implementation == "gloo"
    finally:
        jax.config.update("jax_include_full_tracebacks_in_locations", before[0])
        jax.config.update("jax_cpu_collectives_implementation", before[1])


@pytest.mark.parametrize("sets, needle", [
    # One group cannot be split over two processes (it was run by both, and the
    # gathered result held it twice: a traceback in NEAT's tell).
    (["--set", "neatq.groups=1"], "neatq.groups: 1 cannot be split evenly over 2 "
                                  "processes; use a multiple of 2"),
    (["--set", "neatq.generations=0"], "neatq.generations: must be >= 1, got 0"),
])
def test_a_config_error_over_two_processes_is_one_line_and_writes_nothing(
        tmp_path, sets, needle):
    """Both processes stop cleanly: process 0's one line, nothing from the other's
    coordination client, no run directory."""
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "neatq_jax.cli", "train", *PENDULUM,
                           *sets, "--out", str(out), "--processes", "2",
                           "--no-report"], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "NEATQ_HOST_DEVICES": "2"})
    assert done.returncode == 2, done.stderr
    errors = [line for line in done.stderr.splitlines()
              if not line.startswith("[Gloo]")]  # gloo's own connection notice
    assert errors == [f"neatq: error: {needle}"], done.stderr
    assert not out.exists()


def test_each_process_gives_the_mesh_an_equal_share_of_its_devices():
    """_share: the most devices a process can give so the count splits evenly."""
    two_each, three_each = [["a", "b"], ["c", "d"]], [["a", "b", "c"], ["d", "e", "f"]]
    assert [_share(n, two_each) for n in (1, 2, 3, 4, 6, 8)] == [0, 1, 0, 2, 1, 2]
    assert [_share(n, three_each) for n in (2, 4, 6, 12)] == [1, 2, 3, 3]


def test_two_processes_of_two_devices_each_play_two_groups_as_one_process(
        tmp_path_factory):
    """Two groups over 2 × 2 devices: one device from each process (before, the
    mesh took process 0's two and left process 1 without a share)."""
    one = shared_run(tmp_path_factory, "pendulum")
    out = tmp_path_factory.mktemp("distributed") / "two_by_two"
    base = {**os.environ, "NEATQ_HOST_DEVICES": "2", "NEATQ_NUM_PROCESSES": "2",
            "NEATQ_COORDINATOR": f"127.0.0.1:{distributed._free_port()}"}
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", *PENDULUM, "--set",
           "neatq.generations=1", "--out", str(out), "--quiet", "--no-report"]
    procs = [subprocess.Popen(cmd, env={**base, "NEATQ_PROCESS_ID": str(i)},
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True) for i in range(2)]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    got, want = _records(out)[1], _records(one)[1]
    assert got == want[:1]


def _stat(pid: int | str) -> list[str] | None:
    """Fields of /proc/PID/stat after the command name (state, ppid, ...), or
    None if the process is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (Linux /proc)."""
    stats = {int(d.name): _stat(d.name) for d in Path("/proc").glob("[0-9]*")}
    return [child for child, fields in stats.items()
            if fields and int(fields[1]) == pid and fields[0] != "Z"]


def _gone(pid: int) -> bool:
    fields = _stat(pid)
    return fields is None or fields[0] == "Z"  # Z: exited, not yet reaped


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_launcher_stops_every_process_with_a_checkpoint(tmp_path, signum):
    """SIGTERM to `neatq train --processes 2` goes on to the run (before, the
    launcher died and its two processes trained on, headless); a launcher killed
    outright takes them down too, each after its step, with a checkpoint."""
    out, workers = tmp_path / "run", []
    launcher = subprocess.Popen(
        [sys.executable, "-m", "neatq_jax.cli", "train", *PENDULUM, "--set",
         "neatq.generations=100000", "--out", str(out), "--processes", "2",
         "--no-report", "--quiet"], stderr=subprocess.PIPE, text=True,
        env={**os.environ, "NEATQ_HOST_DEVICES": "2"})
    try:
        deadline = time.monotonic() + 240
        while not any((out / "checkpoints").glob("[0-9]*")):
            assert launcher.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        workers = _children(launcher.pid)
        assert len(workers) == 2
        launcher.send_signal(signum)
        deadline = time.monotonic() + 120
        while not all(_gone(pid) for pid in workers):
            assert time.monotonic() < deadline, "the run's processes live on"
            time.sleep(0.2)
        stderr = launcher.communicate(timeout=60)[1]
    finally:  # on a failure, leave no process of the run behind
        if launcher.poll() is None:
            launcher.kill()
        for pid in workers:
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
    stops = [line for line in stderr.splitlines() if "stopped by SIGTERM" in line]
    assert len(stops) == 1 and "checkpoint saved" in stops[0], stderr  # process 0's
    assert launcher.returncode == (143 if signum == signal.SIGTERM else -9)


def test_native_stdout_goes_to_stderr_without_gloo_connection_lines():
    # gloo prints its connection line on file descriptor 1, where `neatq train`
    # prints its JSON line; Python's own prints must stay on stdout.
    script = "\n".join([
        "import os, sys, threading",
        "from neatq_jax import distributed",
        "distributed.native_stdout_to_stderr()",
        "os.write(1, b'[Gloo] Rank 0 is connected to 1 peer ranks. Expected number "
        "of connected peer ranks is : 1\\nfrom native code\\n')",
        "print('from python')",
        "os.dup2(sys.stdout.fileno(), 1)  # closes the pipe: its reader ends",
        "[t.join() for t in threading.enumerate() if t.daemon]",
    ])
    done = subprocess.run([sys.executable, "-c", script], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "from python\n"
    assert "from native code\n" in done.stderr and "[Gloo]" not in done.stderr

"""One writer per run directory: a second writer, ``--force`` and ``--resume``
included, is refused in one line naming the live process, and so is a reader;
a lock left by a killed run never blocks; signals end in one line."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from faults._common import (
    NOISE,
    QTABLE_TINY,
    SMOKE_QTABLE,
    SMOKE_XOR,
    Outcome,
    assert_clean,
    assert_one_line,
    assert_same_run,
    copy_run,
    neatq,
    no_session_cache,
    snapshot,
)
from neatq_jax import runlock

# A long run of many tiny chunks (stopped long before its end).
LIVE = [str(SMOKE_QTABLE), "--set", "qlearning.episodes=4000", "--set",
        "qlearning.chunk_episodes=2", "--quiet"]


def _start(*argv) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "neatq_jax.cli", *map(str, argv)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)


def _wait_for(path, proc, timeout=120.0):
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < end, f"timed out waiting for {path}"
        time.sleep(0.01)


def _interrupted(run, proc, marker: str, delays: tuple[float, ...]):
    """Yield ``(run, proc, thread)``, where the thread sends ``proc`` a SIGINT
    after each of ``delays`` (seconds) once ``run/marker`` exists; then kill
    ``proc`` if it still runs."""

    def send():
        try:
            _wait_for(run / marker, proc)
        except AssertionError:
            return
        for delay in delays:
            time.sleep(delay)
            proc.send_signal(signal.SIGINT)

    thread = threading.Thread(target=send)
    thread.start()
    yield run, proc, thread
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def double_ctrl_c(tmp_path_factory):
    """A run that gets SIGINT, then a second SIGINT while it saves (a large
    state); started when the module starts, so it runs beside the other tests."""
    run = tmp_path_factory.mktemp("ctrl_c") / "run"
    proc = _start("train", SMOKE_QTABLE, "--out", run, "--quiet",
                  "--set", "qlearning.num_learners=1024", "--set",
                  "qlearning.episodes=4", "--set", "qlearning.chunk_episodes=1")
    yield from _interrupted(run, proc, "metrics.jsonl", (0.0, 0.05))


@pytest.fixture(scope="module")
def compiling_ctrl_c(tmp_path_factory):
    """A run that gets SIGINT while it compiles (before checkpoint 0; no
    compilation cache), started when the module starts."""
    run = tmp_path_factory.mktemp("compiling") / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "neatq_jax.cli", "train", str(SMOKE_XOR), "--out",
         str(run), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, env={**no_session_cache(), "NEATQ_CACHE_DIR": ""})
    # 0.5 s after config.toml: into XorProgram.initial_state's compiles.
    yield from _interrupted(run, proc, "config.toml", (0.5,))


def test_a_second_writer_is_refused_and_a_killed_run_never_blocks(
        tmp_path, capfd, double_ctrl_c, compiling_ctrl_c, qtable_run):
    run = tmp_path / "run"
    proc = _start("train", *LIVE, "--out", run)
    try:
        _wait_for(run / "checkpoints" / "1", proc)
        os.kill(proc.pid, signal.SIGSTOP)  # live, holding the lock, and still
        before = snapshot(run)
        assert runlock.live_pid(run) == proc.pid
        for argv in (["train", SMOKE_QTABLE, "--out", run, "--force"],
                     ["train", SMOKE_QTABLE, "--out", run],
                     ["train", "--resume", run],
                     ["train", "--resume", run, "--force"],
                     ["evaluate", run]):
            assert_one_line(neatq(capfd, *argv), f"pid {proc.pid}", str(run))
        with pytest.raises(runlock.RunLockedError, match=f"pid {proc.pid}"):
            runlock.ensure_not_live(run)
        assert snapshot(run) == before  # nothing of the live run was touched
        proc.kill()
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert runlock.live_pid(run) is None  # the lock file names a dead pid now
    # The dead run's lock blocks no one: --force replaces it (with the config
    # of the qtable_run fixture, whose programs are compiled).
    assert_clean(neatq(capfd, "train", SMOKE_QTABLE, *QTABLE_TINY, "--out", run,
                       "--force", "--quiet"))
    assert_same_run(run, qtable_run)


def test_a_reader_holds_writers_off(tmp_path, capfd, xor_run):
    run = copy_run(xor_run, tmp_path / "run")
    before = snapshot(run)
    with runlock.reading(run):
        refused = neatq(capfd, "train", "--resume", run)
    assert_one_line(refused, "is reading it")
    assert snapshot(run) == before


def test_a_second_ctrl_c_during_a_save_is_one_line(double_ctrl_c):
    """Exit 130, one last line that says how to go on, and no noise from the
    abandoned save."""
    run, proc, thread = double_ctrl_c
    _, err = proc.communicate(timeout=120)
    thread.join()
    *_, last = err.splitlines()
    assert proc.returncode == 130, err
    assert last.startswith("neatq: ") and f"--resume {run}" in last, err
    assert not NOISE.search(err), err
    assert runlock.live_pid(run) is None


def test_ctrl_c_while_compiling_exits_130_and_resumes(capfd, compiling_ctrl_c,
                                                      xor_run):
    """Exit 130 (not a crash in the interpreter's teardown around the abandoned
    compile), one line naming --resume, which then starts the run over."""
    run, proc, thread = compiling_ctrl_c
    _, err = proc.communicate(timeout=120)
    thread.join()
    assert_one_line(Outcome(proc.returncode, "", err), "interrupted",
                    f"--resume {run}", code=130)
    assert not (run / "checkpoints" / "0").exists()  # it was stopped before it
    assert_clean(neatq(capfd, "train", "--resume", run, "--quiet"))
    assert_same_run(run, xor_run)

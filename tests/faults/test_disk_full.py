"""A full disk at each write site of a run: one line and exit 2, then the
recovery command ends the run equal to an uninterrupted one (nothing lost).

The fault is an ``OSError(ENOSPC)`` (or a short write) injected in-process at
the system call a site uses; a checkpoint's data is written by tensorstore, so
there the orbax save itself raises, as it does on a full disk."""

import errno
import os
import subprocess
import sys
from typing import NamedTuple

import orbax.checkpoint as ocp
import pytest

from faults._common import (
    SMOKE_QTABLE,
    SMOKE_XOR,
    Outcome,
    assert_clean,
    assert_one_line,
    assert_same_run,
    neatq,
    no_session_cache,
)
from neatq_jax import cli

FULL = os.strerror(errno.ENOSPC)


def _full() -> OSError:
    return OSError(errno.ENOSPC, FULL)


def _fd_name(fd: int) -> str:
    return os.path.basename(os.readlink(f"/proc/self/fd/{fd}"))


def _replace_fails(name):
    """os.replace onto ``name`` (write_atomic's rename) fails once."""

    def inject(patch):
        real = os.replace
        left = [1]

        def replace(src, dst, *a, **k):
            if os.path.basename(dst) == name and left[0]:
                left[0] -= 1
                raise _full()
            return real(src, dst, *a, **k)

        patch.setattr(os, "replace", replace)

    return inject


def _fsync_fails(name):
    """The fsync of ``name``'s temp file (write_atomic) fails once."""

    def inject(patch):
        real = os.fsync
        left = [1]

        def fsync(fd):
            if _fd_name(fd) == f".{name}.tmp" and left[0]:
                left[0] -= 1
                raise _full()
            return real(fd)

        patch.setattr(os, "fsync", fsync)

    return inject


def _metrics_write_fails(line, short=False):
    """The append of metrics line ``line`` fails (or writes half the line)."""

    def inject(patch):
        real = os.write
        count = [0]

        def write(fd, data):
            if _fd_name(fd) == "metrics.jsonl":
                count[0] += 1
                if count[0] == line:
                    if short:
                        return real(fd, data[: len(data) // 2])
                    raise _full()
            return real(fd, data)

        patch.setattr(os, "write", write)

    return inject


def _checkpoint_fails(step):
    """orbax's save of checkpoint ``step`` fails as on a full disk."""

    def inject(patch):
        real = ocp.CheckpointManager.save

        def save(self, at, *a, **k):
            if at == step:
                raise _full()
            return real(self, at, *a, **k)

        patch.setattr(ocp.CheckpointManager, "save", save)

    return inject


RESUME = ["train", "--resume", "{run}", "--quiet"]
AGAIN = ["train", str(SMOKE_XOR), "--out", "{run}", "--quiet"]
SITES = {
    "config.toml": (_replace_fails("config.toml"), AGAIN),
    "checkpoint 0": (_checkpoint_fails(0), RESUME),
    "checkpoint 3": (_checkpoint_fails(3), RESUME),
    "metrics line 2": (_metrics_write_fails(2), RESUME),
    "metrics short write": (_metrics_write_fails(2, short=True), RESUME),
    "summary.json": (_replace_fails("summary.json"), RESUME),
    "solution.json": (_replace_fails("solution.json"), RESUME),
    "temp file fsync": (_fsync_fails("summary.json"), RESUME),
}


@pytest.mark.parametrize("site", list(SITES))
def test_a_full_disk_is_one_line_and_loses_nothing(tmp_path, capfd, monkeypatch,
                                                   capped_console, xor_run, site):
    inject, recover = SITES[site]
    run = tmp_path / "run"
    with monkeypatch.context() as patch:
        inject(patch)
        failed = neatq(capfd, "train", SMOKE_XOR, "--out", run, "--quiet")
    assert_one_line(failed, FULL)
    assert not list(run.glob(".*.tmp")), "a temp file was left behind"
    assert_clean(neatq(capfd, *(a.format(run=run) for a in recover)))
    assert_same_run(run, xor_run)


# The child caps its own file sizes before it imports anything (a preexec_fn
# would run Python in a fork of this multithreaded process).
CAPPED = """
import resource, runpy, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a kill
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
sys.argv = ["neatq", *sys.argv[2:]]
runpy.run_module("neatq_jax.cli", run_name="__main__")
"""


@pytest.fixture(scope="module")
def capped_console(tmp_path_factory):
    """A ``neatq`` process whose files are capped at 20 kB, so checkpoint 1 fails
    and so do the compilation cache's writes (JAX warns about each); started
    when the module starts, so it runs beside the in-process tests."""
    base = tmp_path_factory.mktemp("capped")
    proc = subprocess.Popen(
        [sys.executable, "-c", CAPPED, "20000", "train", str(SMOKE_QTABLE), "--out",
         str(base / "run"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**no_session_cache(), "NEATQ_CACHE_DIR": str(base / "cache")})
    yield proc
    if proc.poll() is None:
        proc.kill()


def test_the_console_prints_one_line_when_files_cannot_grow(capped_console):
    """The real thing: stderr is the one error line and nothing else."""
    out, err = capped_console.communicate(timeout=300)
    assert_one_line(Outcome(capped_console.returncode, out, err),
                    "cannot write checkpoint 1", os.strerror(errno.EFBIG))


def test_the_console_drops_closed_loop_noise_of_a_failed_save_only():
    """orbax's storage callbacks can arrive after a failed save closed its event
    loop; the console drops those RuntimeErrors and passes every other one on."""
    seen = []
    hook = cli.quiet_closed_loops(lambda u: seen.append(u.exc_value))

    class Unraisable(NamedTuple):
        exc_value: BaseException

    hook(Unraisable(RuntimeError("Event loop is closed")))
    other = RuntimeError("something else")
    hook(Unraisable(other))
    assert seen == [other]

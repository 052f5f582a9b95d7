"""One writer per run directory: an advisory lock held for the whole run.

``neatq train`` (a new run, ``--force`` or ``--resume``) holds an exclusive
``fcntl.flock`` on ``<run>/.neatq.lock`` from before it touches the directory
until the process ends, and writes its pid into the file. A second writer is
refused at once (:class:`RunLockedError`: one line naming the live process, exit
2). The kernel drops the lock when its process dies, so a lock left by a killed
run never blocks: the file may still name the dead pid, but nothing holds it.

:meth:`neatq_jax.rundir.RunDir.create` and :meth:`~neatq_jax.rundir.RunDir.open`
take the lock (:func:`acquire`), so every writer holds it from before it
removes or writes anything; the CLI releases it when its command ends
(:func:`session`), the kernel when the process ends.

Readers (``neatq evaluate``, ``neatq report``) take a shared lock with
:func:`reading`, or check with :func:`ensure_not_live`: a run that is being
written is refused in one line rather than read half-finished, and a writer is
refused while a reader holds the shared lock. Readers never create the lock
file, so reading writes nothing (a read-only run directory is fine).

Locks are per process: a process that holds a directory may take it again
(a no-op), and processes it starts must not (the holder speaks for them; a
multi-process run locks in process 0 only). ``flock`` works on local
filesystems and on NFS (Linux emulates it with byte-range locks there).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from neatq_jax import config as C

LOCK_NAME = ".neatq.lock"
_NO_LOCKS = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)
_held: dict[str, tuple[int, bool]] = {}  # real path -> (fd, exclusive)


class RunLockedError(C.ConfigError):
    """Another live neatq process holds the run directory; one line."""


def _key(path: Path) -> str:
    return os.path.realpath(path)


def holder(path: str | Path) -> tuple[int | None, str | None]:
    """(pid, "WRITE" or "READ") of a process holding ``path``'s lock, as far as
    ``/proc/locks`` tells; else the pid the lock file names and None."""
    lock = Path(path) / LOCK_NAME
    try:
        st = lock.stat()
        with open("/proc/locks") as f:
            rows = f.read().splitlines()
    except OSError:
        rows, st = [], None
    for row in rows:
        parts = row.split()
        if "FLOCK" not in parts or len(parts) < 6:
            continue
        i = parts.index("FLOCK")
        fields = parts[i + 2 :]  # ADVISORY, then type, pid, dev:inode
        if len(fields) >= 3 and fields[2].split(":")[-1] == str(st.st_ino):
            pid = int(fields[1]) if fields[1].isdigit() else 0
            if pid > 0:
                return pid, fields[0]
    try:
        text = lock.read_text().strip()
    except OSError:
        return None, None
    return (int(text), None) if text.isdigit() else (None, None)


def _busy(path: Path, label: str, exclusive: bool) -> RunLockedError:
    """The one-line refusal for a directory another process holds."""
    pid, kind = holder(path)
    who = f"pid {pid}" if pid else "pid unknown"
    if kind == "READ":
        return RunLockedError(
            f"{label} {path}: a neatq evaluate or report ({who}) is reading it; "
            "try again when it has finished")
    stop = f"kill -INT {pid or 'PID'}"
    if not exclusive:
        return RunLockedError(
            f"{label} {path}: a live neatq run ({who}) is writing to it; try again "
            f"when it has finished (or stop it: {stop})")
    return RunLockedError(
        f"{label} {path}: a live neatq run ({who}) is writing to it; wait for it "
        f"to finish, or stop it ({stop}) and continue it with neatq train "
        f"--resume {path}")


def _acquire(path: Path, exclusive: bool, label: str) -> int | None:
    """Open and lock ``path``'s lock file; the fd, or None when a reader finds
    no lock file (no writer has ever held the directory)."""
    lock = path / LOCK_NAME
    try:
        if exclusive:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        else:
            fd = os.open(lock, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        if exclusive:
            raise C.ConfigError(f"{label} {path}: not a directory") from None
        return None
    except OSError as err:
        if not exclusive:
            return None  # unreadable lock file: no writer could have made it so
        raise C.ConfigError(f"{label} {path}: cannot lock it ({err.strerror})"
                            ) from None
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
                    | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise _busy(path, label, exclusive) from None
    except OSError as err:  # a filesystem without locks: run, but say so
        if err.errno not in _NO_LOCKS:
            os.close(fd)
            raise C.ConfigError(f"{label} {path}: cannot lock it ({err.strerror})"
                                ) from None
        print(f"neatq: warning: {path}: its filesystem has no locks "
              f"({err.strerror}); nothing keeps a second run out of it",
              file=sys.stderr, flush=True)
    if exclusive:
        with contextlib.suppress(OSError):  # the pid is a courtesy (disk full)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def _release(fd: int, exclusive: bool) -> None:
    if exclusive:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)  # a finished run names no pid
    os.close(fd)  # closing drops the flock


def acquire(path: str | Path, label: str = "run directory") -> None:
    """Become the one writer of the run directory ``path`` (which must exist)
    until :func:`release`, the end of the :func:`session` that acquired it, or
    the end of the process; raise :class:`RunLockedError` (one line, naming
    the live pid) if another process is. A no-op if this process already is.
    ``label`` starts the message (e.g. ``--out``)."""
    path = Path(path).absolute()
    key = _key(path)
    if key in _held and _held[key][1]:
        return
    _held[key] = (_acquire(path, True, label), True)


def release(path: str | Path) -> None:
    """Stop being ``path``'s writer (nothing if this process is not)."""
    entry = _held.pop(_key(Path(path).absolute()), None)
    if entry is not None:
        _release(*entry)


@contextlib.contextmanager
def session() -> Iterator[None]:
    """Directories acquired within are released on exit (also a decorator: the
    CLI's ``train`` holds its run directory for that command only, so a process
    that runs several commands, such as a test, does not keep them)."""
    before = set(_held)
    try:
        yield
    finally:
        for key in [k for k in _held if k not in before]:
            release(key)


@contextlib.contextmanager
def reading(path: str | Path, label: str = "run directory") -> Iterator[None]:
    """Hold ``path`` shared while reading it; raise :class:`RunLockedError` if a
    live run is writing to it. Creates nothing: a directory without a lock file
    has never been written by a live run of this version. Within a process that
    writes ``path`` itself, a no-op."""
    path = Path(path).absolute()
    key = _key(path)
    if key in _held:
        yield
        return
    fd = _acquire(path, False, label)
    if fd is None:
        yield
        return
    _held[key] = (fd, False)
    try:
        yield
    finally:
        _held.pop(key, None)
        _release(fd, False)


def ensure_not_live(path: str | Path, label: str = "run directory") -> None:
    """Raise :class:`RunLockedError` (one line) if a live run is writing to
    ``path``; return at once otherwise (nothing is held afterwards)."""
    with reading(path, label):
        pass


def live_pid(path: str | Path) -> int | None:
    """The pid of the live process writing to ``path``: None if there is none,
    0 if there is one whose pid cannot be told. Never blocks."""
    try:
        ensure_not_live(path)
    except RunLockedError:
        return holder(path)[0] or 0
    return None

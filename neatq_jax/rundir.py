"""Run directories: resolved config, append-only metrics and atomically written files.

Layout of a run directory::

    config.toml      the resolved config (defaults filled, overrides applied)
    metrics.jsonl    one JSON object per line, appended with a single write each
    summary.json     final results, written atomically (temp file, then rename)
    checkpoints/     orbax checkpoints of the trainer state (see neatq_jax.checkpoint)
    .neatq.lock      the writer's lock (see neatq_jax.runlock)
    ...              experiment artefacts (tables, trajectories, networks)

Every name a run writes is in :data:`ARTEFACTS`; ``--force`` removes exactly
those (and their temp files) before a new run starts, so nothing of an old run
is left next to a new summary. Files of the user's own are left alone.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import os
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from neatq_jax import config as C
from neatq_jax import runlock

RUN_MARKERS = ("config.toml", "metrics.jsonl", "summary.json", "checkpoints")
CHECKPOINT_DIR = "checkpoints"
# Checkpoints skipped as corrupt on a resume are moved here, not deleted.
SKIPPED_CHECKPOINTS = "checkpoints.skipped"
# Everything a run writes at the top of its directory, in the order ``--force``
# removes it: the summary first (a half-cleared directory never looks finished),
# the config last. tests/faults checks that runs write nothing else; a new
# artefact goes in here (or through register_artefact).
ARTEFACTS = [
    "summary.json", "solution.json", "solving_episode.csv", "trajectory.csv",
    "qtable.npy", "learner_keys.npy", "checkpoints", SKIPPED_CHECKPOINTS,
    "metrics.jsonl", "config.toml", "report",
]  # fmt: skip
_PROBE = ".write_probe"
MAX_DEFAULT_SUFFIX = 1000  # runs/<config>-<time>-2 ... -999


def register_artefact(name: str) -> None:
    """Declare another top-level file a run (or a command on it) writes, so
    ``--force`` removes it with the rest (it goes first, with the summary)."""
    if name not in ARTEFACTS:
        ARTEFACTS.insert(0, name)


def _strerror(err: OSError) -> str:
    return err.strerror or str(err) or type(err).__name__


class RunDirError(C.ConfigError):
    """A run directory that cannot be used (not empty, unwritable, ...)."""


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None  # JSON has no NaN/inf; null says "not defined"
    return obj


def dumps(obj: Any) -> str:
    """JSON text of ``obj`` with numpy scalars/arrays converted and NaN as null."""
    return json.dumps(_jsonable(obj), sort_keys=False)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file, fsync and rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):  # a read-only or full directory
            tmp.unlink(missing_ok=True)
        raise RunDirError(f"cannot write {path}: {_strerror(err)}") from None


def file_target(path: str | Path, label: str = "--out") -> Path:
    """``path`` as a file that :func:`write_atomic` can create: its directory
    exists and it is not a directory; one-line RunDirError otherwise. Checked
    before the work whose result it will hold, so none is done in vain."""
    path = Path(path).absolute()
    if path.is_dir():
        raise RunDirError(f"{label} {path}: is a directory, not a file")
    if not path.parent.is_dir():
        raise RunDirError(f"{label} {path}: no directory {path.parent}")
    return path


def make_dir(path: str | Path, label: str = "--out") -> Path:
    """``path`` as an existing, writable directory (made if missing); one-line
    RunDirError otherwise. ``label`` starts the message."""
    path = Path(path).absolute()
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{label} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / _PROBE
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise RunDirError(f"{label} {path}: not writable ({_strerror(err)})"
                          ) from None
    return path


def claim_default(base: str | Path) -> Path:
    """A new directory ``base``, or ``base-2``, ``base-3``, ... if taken: made
    with one ``mkdir`` each, so two runs started in the same second never share
    one."""
    base = Path(base).absolute()
    for i in range(1, MAX_DEFAULT_SUFFIX):
        path = base if i == 1 else base.with_name(f"{base.name}-{i}")
        try:
            path.mkdir(parents=True)
        except FileExistsError:
            continue
        except OSError as err:
            raise RunDirError(f"run directory {path}: cannot make it "
                              f"({_strerror(err)}); choose one with --out") from None
        return path
    raise RunDirError(f"run directory {base}: {MAX_DEFAULT_SUFFIX} runs of that "
                      "name already exist; choose one with --out")


def checkpoint_steps(run_path: str | Path) -> list[int]:
    """Steps with a finished (renamed) checkpoint dir in a run dir, ascending."""
    directory = Path(run_path) / CHECKPOINT_DIR
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit())


def _prefix_ok(data: bytes, lines: int, nbytes: int, sha256: str | None) -> bool:
    """Whether ``data`` starts with ``lines`` whole lines of ``nbytes`` bytes
    (and, if given, that SHA-256)."""
    head = data[:nbytes]
    if (len(head) != nbytes or head.count(b"\n") != lines
            or (nbytes and not head.endswith(b"\n"))):
        return False
    return sha256 is None or hashlib.sha256(head).hexdigest() == sha256


class RunDir:
    """A run directory; create it with :meth:`create`."""

    def __init__(self, path: Path):
        self.path = Path(path).absolute()
        # (lines, bytes, running SHA-256) of metrics.jsonl: read once, then tracked
        self._metrics: tuple[int, int, Any] | None = None

    @classmethod
    def create(cls, path: str | Path, *, force: bool = False,
               label: str = "--out") -> RunDir:
        """Make ``path`` a fresh run dir; refuse another run's dir unless ``force``,
        which removes every artefact of the previous run first (:data:`ARTEFACTS`).

        Takes the directory's lock first (:func:`neatq_jax.runlock.acquire`): a
        directory another live process writes is refused in one line."""
        path = make_dir(path, label)
        runlock.acquire(path, label)  # before anything is removed or written
        run = cls(path)
        found = [m for m in RUN_MARKERS if (path / m).exists()]
        if found and not force:
            raise RunDirError(
                f"{label} {path}: already holds a run ({found[0]}); use --resume "
                "to continue it or --force to overwrite it"
            )
        if force:
            run.clear(label)
        return run

    def clear(self, label: str = "--force", keep: Sequence[str] = ()) -> None:
        """Remove every artefact a run writes (:data:`ARTEFACTS`, temp files
        included) but ``keep``, summary first and config last; other files stay."""
        for name in [n for n in [*ARTEFACTS, _PROBE] if n not in keep]:
            for target in (self.path / name, self.path / f".{name}.tmp"):
                try:
                    if target.is_dir() and not target.is_symlink():
                        shutil.rmtree(target)
                    else:
                        target.unlink(missing_ok=True)
                except OSError as err:
                    raise RunDirError(f"{label} {self.path}: cannot remove "
                                      f"{target.name} ({_strerror(err)})") from None
        self._metrics = None

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """Open an existing run dir to continue it (``--resume``), taking its
        lock (:func:`neatq_jax.runlock.acquire`)."""
        path = Path(path).absolute()
        if not (path / "config.toml").is_file():
            raise RunDirError(f"--resume {path}: not a run directory (no config.toml)")
        if not os.access(path, os.W_OK):
            raise RunDirError(f"--resume {path}: not writable")
        runlock.acquire(path, "--resume")
        run = cls(path)
        run.unstarted()  # refuses a run that lost its checkpoints, before compiling
        return run

    def unstarted(self) -> bool:
        """Whether the run stopped before its first checkpoint (no checkpoint,
        no metrics, no summary), so ``--resume`` starts it over. A run with
        metrics or a summary but no checkpoint cannot be continued: RunDirError."""
        if checkpoint_steps(self.path):
            return False
        lines = self.metrics_position()[0]
        if lines or self.file("summary.json").exists():
            held = f"{lines} metrics line(s)" if lines else "a summary"
            raise RunDirError(
                f"--resume {self.path}: no checkpoint in it, but it holds {held}; "
                "it cannot be continued: start it over with --force")
        return True

    def file(self, name: str) -> Path:
        """Absolute path of a file inside the run dir."""
        return self.path / name

    def write_config(self, cfg: C.Config) -> None:
        """Write the resolved config as ``config.toml``."""
        write_atomic(self.file("config.toml"), C.to_toml(cfg).encode())

    def read_config(self) -> C.Config:
        """Read back ``config.toml`` as a plain dict."""
        return C.read_toml(self.file("config.toml"))

    def _read_metrics(self) -> bytes:
        """The bytes of ``metrics.jsonl`` (empty if it does not exist)."""
        try:
            return self.file("metrics.jsonl").read_bytes()
        except FileNotFoundError:
            return b""
        except OSError as err:
            raise RunDirError(f"cannot read {self.file('metrics.jsonl')}: "
                              f"{_strerror(err)}") from None

    def _metrics_state(self) -> tuple[int, int, Any]:
        if self._metrics is None:
            data = self._read_metrics()
            self._metrics = (data.count(b"\n"), len(data), hashlib.sha256(data))
        return self._metrics

    def append_metrics(self, record: dict[str, Any]) -> None:
        """Append one JSON line to ``metrics.jsonl`` with a single O_APPEND write."""
        line = (dumps(record) + "\n").encode()
        lines, nbytes, digest = self._metrics_state()
        path = self.file("metrics.jsonl")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
            try:
                if os.write(fd, line) != len(line):  # a full disk can cut it short
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as err:
            raise RunDirError(f"cannot append to {path}: {_strerror(err)}") from None
        digest = digest.copy()
        digest.update(line)
        self._metrics = (lines + 1, nbytes + len(line), digest)

    def metrics_records(self) -> list[dict[str, Any]]:
        """The records of ``metrics.jsonl``; a line that is not a JSON object is
        left out (the summary's diagnostics should not fail a finished run)."""
        records = []
        for line in self._read_metrics().splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                records.append(record)
        return records

    def metrics_position(self) -> tuple[int, int]:
        """(lines, bytes) of ``metrics.jsonl`` as this run wrote it; a checkpoint
        records them."""
        lines, nbytes, _ = self._metrics_state()
        return lines, nbytes

    def metrics_sha256(self) -> str:
        """SHA-256 (hex) of ``metrics.jsonl`` as this run wrote it; a checkpoint
        records it, so a resume can tell a damaged line from an intact one."""
        return self._metrics_state()[2].hexdigest()

    def metrics_match(self, lines: int, nbytes: int, sha256: str | None = None
                      ) -> bool:
        """Whether ``metrics.jsonl`` starts with the ``lines`` lines (``nbytes``
        bytes, SHA-256 ``sha256`` if known) a checkpoint recorded."""
        return _prefix_ok(self._read_metrics(), lines, nbytes, sha256)

    def rewind_metrics(self, lines: int, nbytes: int, sha256: str | None = None
                       ) -> None:
        """Cut ``metrics.jsonl`` back to its first ``lines`` lines, atomically.

        Used on resume, so lines written after the restored checkpoint are
        dropped (and then rewritten) instead of duplicated. ``nbytes`` (and
        ``sha256``, when the checkpoint recorded it) describe those lines: a file
        that does not start with exactly them is refused.
        """
        path = self.file("metrics.jsonl")
        data = self._read_metrics()
        if not _prefix_ok(data, lines, nbytes, sha256):
            found = data.count(b"\n")
            raise RunDirError(
                f"{path}: holds {found} lines, but the checkpoint "
                f"recorded {lines} lines ({nbytes} bytes); it was changed outside "
                "neatq"
            )
        head = data[:nbytes]
        if len(data) != nbytes:
            write_atomic(path, head)
        self._metrics = (lines, nbytes, hashlib.sha256(head))

    def write_json(self, name: str, obj: Any) -> None:
        """Write ``obj`` as indented JSON, atomically."""
        write_atomic(
            self.file(name), (json.dumps(_jsonable(obj), indent=2) + "\n").encode()
        )

    def write_npy(self, name: str, array: np.ndarray) -> None:
        """Write a ``.npy`` array, atomically."""
        buf = io.BytesIO()
        np.save(buf, np.asarray(array))
        write_atomic(self.file(name), buf.getvalue())

    def write_csv(
        self, name: str, header: Sequence[str], rows: Iterable[Sequence[Any]]
    ) -> None:
        """Write a CSV file with a header row, atomically."""
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        write_atomic(self.file(name), buf.getvalue().encode())

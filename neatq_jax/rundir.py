"""Run directories: resolved config, append-only metrics and atomically written files.

Layout of a run directory::

    config.toml      the resolved config (defaults filled, overrides applied)
    metrics.jsonl    one JSON object per line, appended with a single write each
    summary.json     final results, written atomically (temp file, then rename)
    checkpoints/     orbax checkpoints of the trainer state (see neatq_jax.checkpoint)
    ...              experiment artefacts (tables, trajectories, networks)
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from neatq_jax import config as C

RUN_MARKERS = ("config.toml", "metrics.jsonl", "summary.json", "checkpoints")
# Checkpoints skipped as corrupt on a resume are moved here, not deleted.
SKIPPED_CHECKPOINTS = "checkpoints.skipped"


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
        tmp.unlink(missing_ok=True)
        raise RunDirError(f"cannot write {path}: {err.strerror}") from None


class RunDir:
    """A run directory; create it with :meth:`create`."""

    def __init__(self, path: Path):
        self.path = Path(path).absolute()
        self._metrics_lines: int | None = None  # counted lazily, then tracked

    @classmethod
    def create(cls, path: str | Path, *, force: bool = False) -> RunDir:
        """Make ``path`` a fresh run dir; refuse another run's dir unless ``force``."""
        path = Path(path).absolute()
        if path.exists() and not path.is_dir():
            raise RunDirError(f"--out {path}: exists and is not a directory")
        if path.is_dir() and not force:
            found = [m for m in RUN_MARKERS if (path / m).exists()]
            if found:
                raise RunDirError(
                    f"--out {path}: already holds a run ({found[0]}); use --resume "
                    "to continue it or --force to overwrite it"
                )
        try:
            path.mkdir(parents=True, exist_ok=True)
            probe = path / ".write_probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as err:
            raise RunDirError(f"--out {path}: not writable ({err.strerror})") from None
        run = cls(path)
        if force:
            (run.path / "metrics.jsonl").unlink(missing_ok=True)
            (run.path / "summary.json").unlink(missing_ok=True)
            # Old checkpoints would otherwise be resumed into the new run.
            for name in ("checkpoints", SKIPPED_CHECKPOINTS):
                shutil.rmtree(run.path / name, ignore_errors=True)
        return run

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """Open an existing run dir to continue it (``--resume``)."""
        path = Path(path).absolute()
        if not (path / "config.toml").is_file():
            raise RunDirError(f"--resume {path}: not a run directory (no config.toml)")
        if not os.access(path, os.W_OK):
            raise RunDirError(f"--resume {path}: not writable")
        return cls(path)

    def file(self, name: str) -> Path:
        """Absolute path of a file inside the run dir."""
        return self.path / name

    def write_config(self, cfg: C.Config) -> None:
        """Write the resolved config as ``config.toml``."""
        write_atomic(self.file("config.toml"), C.to_toml(cfg).encode())

    def read_config(self) -> C.Config:
        """Read back ``config.toml`` as a plain dict."""
        return C.read_toml(self.file("config.toml"))

    def append_metrics(self, record: dict[str, Any]) -> None:
        """Append one JSON line to ``metrics.jsonl`` with a single O_APPEND write."""
        line = (dumps(record) + "\n").encode()
        try:
            fd = os.open(
                self.file("metrics.jsonl"), os.O_WRONLY | os.O_APPEND | os.O_CREAT
            )
            try:
                lines = self.metrics_position()[0]
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as err:
            raise RunDirError(
                f"cannot append to metrics.jsonl: {err.strerror}"
            ) from None
        self._metrics_lines = lines + 1

    def metrics_position(self) -> tuple[int, int]:
        """(lines, bytes) of ``metrics.jsonl`` now; a checkpoint records them."""
        path = self.file("metrics.jsonl")
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            return 0, 0
        if self._metrics_lines is None:
            self._metrics_lines = path.read_bytes().count(b"\n")
        return self._metrics_lines, size

    def rewind_metrics(self, lines: int, nbytes: int) -> None:
        """Cut ``metrics.jsonl`` back to its first ``lines`` lines, atomically.

        Used on resume, so lines written after the restored checkpoint are
        dropped (and then rewritten) instead of duplicated. ``nbytes`` is their
        recorded length: a file that does not start with exactly that is refused.
        """
        path = self.file("metrics.jsonl")
        data = path.read_bytes() if path.exists() else b""
        head = data[:nbytes]
        if (
            len(head) != nbytes
            or head.count(b"\n") != lines
            or (nbytes and not head.endswith(b"\n"))
        ):
            found = data.count(b"\n")
            raise RunDirError(
                f"{path}: holds {found} lines, but the checkpoint "
                f"recorded {lines} lines ({nbytes} bytes); it was changed outside "
                "neatq"
            )
        if len(data) != nbytes:
            write_atomic(path, head)
        self._metrics_lines = lines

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

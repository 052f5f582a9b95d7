"""Checkpoint and resume of a trainer-state pytree with orbax (SPEC §8, issue 6).

Every experiment keeps its trainer state as one pytree of arrays and saves it
with a :class:`Checkpointer` after each step (a generation, or a chunk of
episodes for the tabular learner)::

    <run>/checkpoints/<step>/state/   the pytree (orbax StandardSave, OCDBT)
    <run>/checkpoints/<step>/meta/    JSON metadata (see :meth:`Checkpointer.save`)

Crash safety rests on orbax's atomic save: a step is written under
``<step>.orbax-checkpoint-tmp`` and renamed to ``<step>`` only when complete, so
a process killed mid-save (or a full disk) leaves every earlier step intact. A
SHA-256 of the state's bytes is stored in the metadata because orbax does not
detect flipped bytes in a data file (it restores them silently). On resume,
:meth:`Checkpointer.resume` takes the newest step that restores and verifies,
warns on stderr (one line) about every newer one it skips and moves those to
``<run>/checkpoints.skipped/``, and cuts ``metrics.jsonl`` back to the lines
written when that step was saved, so the resumed run rewrites the rest exactly.
A checkpoint records those lines' count, length and SHA-256: when
``metrics.jsonl`` no longer holds them intact (cut short, damaged), the resume
falls back to the newest checkpoint whose lines it does hold, in one warning
line. A run with no checkpoint yet (stopped before checkpoint 0) starts over.

PRNG keys are stored as ``jax.random.key_data`` (typed keys in the state are
converted on save and re-wrapped on restore); restores use an explicit target
built from a template state, with strict shapes and dtypes.

SIGINT/SIGTERM: inside :class:`GracefulStop` the first signal only sets a flag;
the training loop checks it between compiled steps, saves, and raises
:class:`Interrupted`, which the CLI turns into exit 130/143 with a resume hint.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import logging
import os
import re
import shutil
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from neatq_jax import __version__
from neatq_jax import config as C
from neatq_jax.rundir import (
    CHECKPOINT_DIR,
    SKIPPED_CHECKPOINTS,
    RunDir,
    checkpoint_steps,
    write_atomic,
)

FORMAT = 1  # bump when the metadata layout changes
_ITEMS = ("state", "meta")
_TMP = re.compile(r"^(\d+)\.orbax-checkpoint-tmp")
_REQUIRED_META = ("step", "state_sha256", "metrics_lines", "metrics_bytes")

PyTree = Any


class CheckpointError(C.ConfigError):
    """A checkpoint that cannot be written or resumed; the message is one line."""


class Interrupted(KeyboardInterrupt):
    """Training stopped on SIGINT/SIGTERM after saving a checkpoint.

    A KeyboardInterrupt, so no ``except Exception`` in a training loop swallows
    it and the CLI's Ctrl-C handler reports it (with :attr:`exit_code`).
    """

    def __init__(self, signum: int, run_path: Path, detail: str):
        """``detail`` says where training stopped, e.g. "after 3000/9000 episodes"."""
        self.signum = signum
        self.exit_code = 128 + signum  # the shell convention: 130 SIGINT, 143 TERM
        name = signal.Signals(signum).name
        super().__init__(
            f"stopped by {name} {detail}; checkpoint saved; continue with: "
            f"neatq train --resume {run_path}"
        )


@dataclass(frozen=True)
class Restored:
    """A restored checkpoint: its step, the state pytree and its JSON metadata."""

    step: int
    state: PyTree
    metadata: dict[str, Any]


def warn(message: str) -> None:
    """Print one ``neatq: warning: ...`` line on stderr."""
    print(f"neatq: warning: {message}", file=sys.stderr, flush=True)


def config_sha256(config_text: str) -> str:
    """SHA-256 (hex) of a resolved config's TOML text."""
    return hashlib.sha256(config_text.encode()).hexdigest()


def _is_key(x: Any) -> bool:
    """Whether ``x`` is an array of typed PRNG keys."""
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(
        x.dtype, jax.dtypes.prng_key
    )


def _storable(state: PyTree) -> PyTree:
    """``state`` with typed PRNG keys as key data and Python scalars as arrays."""

    def leaf(x):
        """One leaf, storable."""
        if _is_key(x):
            return jax.random.key_data(x)
        if isinstance(x, jax.Array | np.ndarray):
            return x
        return np.asarray(x)  # numpy scalars and ints: int64 survives x64 off

    return jax.tree.map(leaf, state)


def _target(template: PyTree) -> PyTree:
    """The explicit restore target of a template state (arrays or abstract)."""

    def leaf(x):
        """One leaf's restore target."""
        if _is_key(x):
            x = jax.random.key_data(x)
        if isinstance(x, jax.ShapeDtypeStruct):
            return x
        if isinstance(x, jax.Array):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
        return np.asarray(x)  # numpy leaves come back as numpy, dtype kept

    return jax.tree.map(leaf, template)


def _rewrap(template: PyTree, restored: PyTree) -> PyTree:
    """Turn key data back into typed keys where the template holds typed keys."""
    return jax.tree.map(
        lambda t, r: (
            jax.random.wrap_key_data(r, impl=jax.random.key_impl(t))
            if _is_key(t)
            else r
        ),
        template,
        restored,
    )


def _shapes(tree: PyTree) -> dict[str, tuple[int, ...]]:
    """Leaf shapes by path ``a.b.c``; dict keys and attributes name alike, so a
    NamedTuple and orbax's dict of it agree."""

    def name(path: tuple[Any, ...]) -> str:
        return ".".join(
            str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k))))
            for k in path
        )

    return {
        name(path): tuple(getattr(leaf, "shape", np.shape(leaf)))
        for path, leaf in jax.tree_util.tree_leaves_with_path(tree)
    }


def state_sha256(state: PyTree) -> str:
    """SHA-256 over every leaf's dtype, shape and bytes, in tree order."""
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(jax.device_get(_storable(state))):
        arr = np.ascontiguousarray(leaf)
        digest.update(f"{arr.dtype.str}{arr.shape}".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()


def _reason(err: BaseException) -> str:
    """A short one-line reason for an orbax/tensorstore/OS error."""
    text = str(err)
    code = re.search(r"os_error_code='(\d+)'", text)
    if code:
        return os.strerror(int(code.group(1)))
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    line = (text.splitlines() or [type(err).__name__])[0].strip()
    line = line.split(" See full TensorStore details")[0]
    return f"{type(err).__name__}: {line[:160]}"


@contextlib.contextmanager
def _quiet_orbax() -> Iterator[None]:
    """Silence orbax's absl logging and unraisable-coroutine tracebacks.

    A failed save or restore logs multi-line tracebacks from orbax's worker
    threads; the error itself reaches us as an exception, which we report in
    one line.
    """
    logger = logging.getLogger("absl")
    level, hook = logger.level, sys.unraisablehook
    logger.setLevel(logging.CRITICAL)
    sys.unraisablehook = lambda _info: None
    try:
        yield
    except BaseException:
        gc.collect()  # finalise orbax's failed coroutines while still quiet
        raise
    finally:
        logger.setLevel(level)
        sys.unraisablehook = hook


_managers_opened = 0  # orbax managers created in this process (see managers_opened)


def managers_opened() -> int:
    """How many orbax checkpoint managers this process has created: a command
    that created none has no failed save or restore to clean up after."""
    return _managers_opened


class Checkpointer:
    """Saves and restores a run's trainer state under ``<run>/checkpoints``.

    ``keep`` and ``every`` default to the config's ``[checkpoint]`` section.
    Use as a context manager (or call :meth:`close`) so pending writes finish.
    """

    def __init__(
        self,
        run: RunDir,
        cfg: C.Config,
        *,
        keep: int | None = None,
        every: int | None = None,
    ):
        """Checkpoint ``run`` (config ``cfg``) under ``run/checkpoints``."""
        section = cfg.get("checkpoint", {})
        self.run = run
        self.keep = int(keep or section.get("keep", 3))
        self.every = int(every or section.get("every", 1))
        self.directory = (run.path / CHECKPOINT_DIR).absolute()  # orbax: absolute
        self.config_text = C.to_toml(cfg)
        self.config_sha256 = config_sha256(self.config_text)
        self.last_saved: int | None = None
        self.save_seconds: list[float] = []  # duration of each save, for overheads
        self._manager: ocp.CheckpointManager | None = None

    def __enter__(self) -> Checkpointer:
        """Return self; :meth:`close` runs on exit."""
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        """Finish pending writes and close the manager."""
        if exc_type is None:
            self.close()
        else:  # don't let a second failure hide the error being raised
            with contextlib.suppress(Exception):
                self.close()

    def _mgr(self) -> ocp.CheckpointManager:
        """The orbax manager, created on first use."""
        if self._manager is None:
            options = ocp.CheckpointManagerOptions(
                max_to_keep=self.keep,
                enable_async_checkpointing=False,  # errors surface at save()
                create=True,
                # In a multi-process run only process 0 saves (host copies of the
                # state): orbax must not wait for the others at its barriers.
                multiprocessing_options=ocp.options.MultiprocessingOptions(
                    primary_host=0, active_processes={jax.process_index()}),
            )
            global _managers_opened
            _managers_opened += 1
            try:
                with _quiet_orbax():
                    self._manager = ocp.CheckpointManager(
                        self.directory, options=options, item_names=_ITEMS
                    )
            except Exception as err:
                raise CheckpointError(
                    f"cannot use checkpoint directory {self.directory}: {_reason(err)}"
                ) from None
        return self._manager

    def close(self) -> None:
        """Wait for pending writes and release the orbax manager."""
        if self._manager is not None:
            with _quiet_orbax():
                self._manager.wait_until_finished()
                self._manager.close()
            self._manager = None

    def should_save(self, step: int) -> bool:
        """Whether ``step`` is due by ``every`` (step 0 and forced saves aside)."""
        return step % self.every == 0

    def save(
        self,
        step: int,
        state: PyTree,
        *,
        wall_time_s: float,
        extra: dict[str, Any] | None = None,
        force: bool = False,
    ) -> bool:
        """Save ``state`` as checkpoint ``step`` if due (or ``force``); True if saved.

        Call it after the step's ``metrics.jsonl`` line is appended: the metadata
        records the file's length then, so a resume neither loses nor repeats a
        line. Metadata: format, step, config hash and text, package/jax/orbax
        versions, ``wall_time_s`` used so far, ``metrics_lines``/``metrics_bytes``,
        a SHA-256 of the state, the save time, and ``extra`` (JSON values).
        """
        if step == self.last_saved or not (force or self.should_save(step)):
            return False
        t0 = time.perf_counter()
        state = _storable(state)
        if jax.process_count() > 1:  # orbax saves process-local arrays as host data
            state = jax.device_get(state)
        lines, nbytes = self.run.metrics_position()
        meta = {
            "format": FORMAT,
            "step": step,
            "config_sha256": self.config_sha256,
            "config_toml": self.config_text,
            "package_version": __version__,
            "jax_version": jax.__version__,
            "orbax_version": ocp.__version__,
            "wall_time_s": float(wall_time_s),
            "metrics_lines": lines,
            "metrics_bytes": nbytes,
            "metrics_sha256": self.run.metrics_sha256(),
            "state_sha256": state_sha256(state),
            "saved_unix_time": time.time(),
            "extra": extra or {},
        }
        mgr = self._mgr()
        try:
            with _quiet_orbax():
                mgr.save(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardSave(state),
                        meta=ocp.args.JsonSave(meta),
                    ),
                    force=True,  # the every-N policy is ours (should_save)
                )
                mgr.wait_until_finished()
        except Exception as err:
            self._remove_tmp(step)
            kept = ("earlier checkpoints are intact, continue with" if step else
                    "no checkpoint was written yet; start it again with")
            raise CheckpointError(
                f"cannot write checkpoint {step} to {self.directory}: "
                f"{_reason(err)}; {kept} neatq train --resume {self.run.path} once "
                "this is fixed"
            ) from None
        self.last_saved = step
        self.save_seconds.append(time.perf_counter() - t0)
        return True

    def _remove_tmp(self, step: int | None = None) -> list[int]:
        """Delete orbax tmp dirs (of ``step``, or all); return their steps."""
        found = []
        if self.directory.is_dir():
            for path in self.directory.iterdir():
                m = _TMP.match(path.name)
                if m and (step is None or int(m.group(1)) == step):
                    found.append(int(m.group(1)))
                    shutil.rmtree(path, ignore_errors=True)
        return sorted(found)

    def _shape_mismatch(self, step: int, target: PyTree) -> str | None:
        """How checkpoint ``step``'s arrays differ from ``target``'s (other names,
        or the first other shape), described; None if they agree or the metadata
        cannot be read (the restore then reports what is wrong)."""
        try:
            with _quiet_orbax():
                meta = ocp.StandardCheckpointer().metadata(
                    self.directory / str(step) / _ITEMS[0]
                )
            saved = _shapes(getattr(meta, "item_metadata", meta))
        except Exception:
            return None
        if not saved:  # unreadable metadata: the restore says what is wrong
            return None
        wanted = _shapes(target)
        lacks = sorted(set(wanted) - set(saved))
        extra = sorted(set(saved) - set(wanted))
        if lacks or extra:
            return (f"other arrays ({'lacks ' + lacks[0] if lacks else ''}"
                    f"{', ' if lacks and extra else ''}"
                    f"{'has ' + extra[0] if extra else ''} there); it was saved by "
                    "another task or version")
        for name, shape in wanted.items():
            if saved[name] != shape:
                return (f"arrays of other sizes ({name} is {list(saved[name])} "
                        f"there but {list(shape)} here)")
        return None

    def _restore_step(self, step: int, target: PyTree) -> tuple[PyTree, dict]:
        """State and metadata of checkpoint ``step``, verified (raises if not)."""
        with _quiet_orbax():
            out = self._mgr().restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(target, strict=True),
                    meta=ocp.args.JsonRestore(),
                ),
            )
        state, meta = out.state, out.meta
        missing = [k for k in _REQUIRED_META if k not in (meta or {})]
        if missing:
            raise ValueError(f"metadata lacks {', '.join(missing)}")
        if state_sha256(state) != meta["state_sha256"]:
            raise ValueError("state does not match its SHA-256")
        return state, dict(meta)

    def _read_meta(self, step: int) -> dict[str, Any] | None:
        """Checkpoint ``step``'s metadata alone, or None if it cannot be read."""
        try:
            with _quiet_orbax():
                out = self._mgr().restore(
                    step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
            return dict(out.meta)
        except Exception:
            return None

    def _metrics_mismatch(self, step: int) -> bool:
        """Whether ``metrics.jsonl`` lacks (or has damaged) the lines checkpoint
        ``step`` recorded; unreadable metadata is left to the restore."""
        meta = self._read_meta(step)
        if meta is None or "metrics_bytes" not in meta:
            return False
        return not self.run.metrics_match(
            int(meta.get("metrics_lines", -1)), int(meta["metrics_bytes"]),
            meta.get("metrics_sha256"))

    def restore_latest(self, template: PyTree, *, match_metrics: bool = False
                       ) -> Restored:
        """Restore the newest checkpoint that reads and verifies.

        ``template`` is a state of the right structure (concrete arrays or
        ``jax.ShapeDtypeStruct`` leaves); shapes and dtypes must match exactly.
        Newer unreadable or corrupt steps are skipped with one warning line each
        and moved to ``<run>/checkpoints.skipped``; raises CheckpointError when
        there is none. With ``match_metrics``, steps whose recorded lines
        ``metrics.jsonl`` no longer holds intact are skipped (and moved) too,
        with one warning line.
        """
        complete = checkpoint_steps(self.run.path)
        newest = complete[-1] if complete else -1
        for step in self._remove_tmp():  # leftovers of interrupted/failed saves
            if step > newest:
                warn(
                    f"checkpoint {step} in {self.directory} is incomplete (its save "
                    "was interrupted); skipped"
                )
        if not complete:
            raise CheckpointError(f"no checkpoint in {self.run.path}")
        mgr = self._mgr()
        mgr.reload()
        target = _target(template if jax.process_count() == 1
                         else jax.device_get(_storable(template)))
        # Other shapes are the config's doing, not corruption: say so, and
        # neither try nor set aside any checkpoint.
        mismatch = self._shape_mismatch(complete[-1], target)
        if mismatch:
            raise CheckpointError(
                f"checkpoint {complete[-1]} in {self.directory} holds {mismatch}; "
                "a resume cannot change array sizes (population size, n_max, "
                "c_max, episode length) or the task: resume with the config it "
                "was saved with"
            )
        failed: list[int] = []
        unmatched: list[int] = []
        last_reason = "orbax lists no step"
        steps = sorted(mgr.all_steps(), reverse=True)
        for i, step in enumerate(steps):
            if match_metrics and self._metrics_mismatch(step):
                unmatched.append(step)
                continue
            try:
                state, meta = self._restore_step(step, target)
            except Exception as err:
                failed.append(step)
                then = (
                    f"falling back to checkpoint {steps[i + 1]}"
                    if i + 1 < len(steps)
                    else "no older checkpoint left"
                )
                warn(
                    f"checkpoint {step} in {self.directory} is unreadable or "
                    f"corrupt ({_reason(err)}); {then}"
                )
                last_reason = _reason(err)
                continue
            self._set_aside(failed)
            self._set_aside(unmatched, quiet=True)
            if unmatched:
                warn(f"{self.run.file('metrics.jsonl')} lacks or has damaged lines "
                     f"that checkpoint(s) {sorted(unmatched)} recorded; resuming "
                     f"from checkpoint {step}, the newest that matches its first "
                     f"{meta['metrics_lines']} lines (the newer ones are moved to "
                     f"{self.run.path / SKIPPED_CHECKPOINTS})")
            self.last_saved = step
            return Restored(step, _rewrap(template, state), meta)
        if unmatched and not failed:
            found = self.run.metrics_position()[0]
            raise CheckpointError(
                f"{self.run.file('metrics.jsonl')} is damaged or cut short ("
                f"{found} lines): it matches none of the checkpoints "
                f"{sorted(unmatched)}; nothing was changed; start the run over "
                "with --force"
            )
        raise CheckpointError(
            f"no usable checkpoint in {self.directory} (newest: {last_reason})"
        )

    def _set_aside(self, steps: list[int], quiet: bool = False) -> None:
        """Move skipped steps out of orbax's directory so they can be re-saved."""
        if not steps:
            return
        aside = self.run.path / SKIPPED_CHECKPOINTS
        aside.mkdir(exist_ok=True)
        for step in steps:
            dest = aside / f"{step}-{time.strftime('%Y%m%d-%H%M%S')}"
            os.replace(self.directory / str(step), dest)
        if not quiet:
            warn(f"moved skipped checkpoint(s) {steps} to {aside}")
        self._mgr().reload()

    def unstarted(self) -> bool:
        """Whether the run stopped before its first checkpoint (killed while
        compiling, or checkpoint 0 failed): True once the leftovers of that save
        are gone and ``config.toml`` is this config, so it can start over (see
        :meth:`~neatq_jax.rundir.RunDir.unstarted`)."""
        if not self.run.unstarted():
            return False
        if jax.process_index() == 0:  # one process of a multi-process run tidies
            self._remove_tmp()
            path = self.run.file("config.toml")
            if not path.is_file() or path.read_text() != self.config_text:
                write_atomic(path, self.config_text.encode())
        return True

    def resume(self, template: PyTree, *, force: bool = False,
               last_step: int | None = None, unit: str = "steps") -> Restored:
        """Restore the latest checkpoint, check its config and rewind metrics.

        The checkpoint is the newest that restores, verifies and matches the
        intact lines of ``metrics.jsonl``. A config other than the one it was
        saved with is refused, naming the differing keys, unless ``force``; so is
        a checkpoint past ``last_step`` (a resume cannot shorten a run).
        ``metrics.jsonl`` is then cut to the lines it held at that checkpoint
        (atomically), and the run's ``config.toml`` becomes this config.
        """
        restored = self.restore_latest(template, match_metrics=True)
        meta = restored.metadata
        if meta.get("config_sha256") != self.config_sha256 and not force:
            try:
                saved = tomllib.loads(meta.get("config_toml", ""))
                keys = C.diff_keys(saved, tomllib.loads(self.config_text))
            except tomllib.TOMLDecodeError:
                keys = ["(saved config unreadable)"]
            raise CheckpointError(
                f"config differs from the one checkpoint {restored.step} was saved "
                f"with, in: {', '.join(keys) or '(formatting)'}; pass --force to "
                "resume with it anyway"
            )
        if last_step is not None and restored.step > last_step:
            raise CheckpointError(
                f"checkpoint {restored.step} is past the {last_step} {unit} this "
                "config runs; a resume cannot shorten a run (resume with at least "
                f"{restored.step} {unit}, or start over with --force)"
            )
        self.run.rewind_metrics(int(meta["metrics_lines"]), int(meta["metrics_bytes"]),
                                meta.get("metrics_sha256"))
        # Only now, with a state that fits, does a --force config replace the
        # run's: a refused resume leaves config.toml as it was.
        path = self.run.file("config.toml")
        if not path.is_file() or path.read_text() != self.config_text:
            write_atomic(path, self.config_text.encode())
        return restored


class RememberedInterrupt:
    """Within ``with``, SIGINT raises KeyboardInterrupt as Python's default
    handler does, and is also remembered until :meth:`delivered` is called.

    A KeyboardInterrupt raised while Python runs a gc callback or a finalizer
    (JAX registers one) is handed to ``sys.unraisablehook`` and lost, so a
    Ctrl-C while compiling could go unnoticed; :class:`GracefulStop` raises a
    remembered one when the training loop starts. Such a KeyboardInterrupt is
    not printed ("Exception ignored ..."): it is not lost, only delayed.
    """

    pending = False  # a SIGINT arrived and no one has caught it yet

    def __enter__(self) -> RememberedInterrupt:
        """Install the handler (only possible in the main thread)."""
        RememberedInterrupt.pending = False  # a new session starts clean
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        self._old_hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        return self

    def _unraisable(self, unraisable: Any) -> None:
        """Drop a remembered KeyboardInterrupt; pass anything else on."""
        if not (RememberedInterrupt.pending
                and isinstance(unraisable.exc_value, KeyboardInterrupt)):
            self._old_hook(unraisable)

    @staticmethod
    def _handle(signum: int, frame: Any) -> None:
        RememberedInterrupt.pending = True
        signal.default_int_handler(signum, frame)

    @staticmethod
    def delivered() -> None:
        """The KeyboardInterrupt was caught: nothing left to deliver."""
        RememberedInterrupt.pending = False

    def __exit__(self, *exc: Any) -> None:
        """Restore the previous handler and unraisable hook."""
        sys.unraisablehook = self._old_hook
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


class GracefulStop:
    """Within ``with``, the first SIGINT/SIGTERM only sets :attr:`signum`.

    The training loop polls :attr:`requested` between compiled steps (a compiled
    call cannot be interrupted), saves and raises :class:`Interrupted`. The
    previous handlers come back at once, so a second signal aborts as usual.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        """No signal yet; handlers are installed by ``__enter__``."""
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal has arrived."""
        return self.signum is not None

    def _handle(self, signum: int, _frame: Any) -> None:
        """Record the signal and restore the previous handlers."""
        self.signum = signum
        self._restore()
        print(
            f"neatq: {signal.Signals(signum).name} received; saving a checkpoint "
            "after the current step (send it again to abort)",
            file=sys.stderr,
            flush=True,
        )

    def _restore(self) -> None:
        """Put back the handlers that were active before ``__enter__``."""
        for signum, handler in self._old.items():
            signal.signal(signum, handler)
        self._old = {}

    def __enter__(self) -> GracefulStop:
        """Install the handlers (only possible in the main thread); raise a
        SIGINT that arrived before and was lost (:class:`RememberedInterrupt`)."""
        if RememberedInterrupt.pending:
            raise KeyboardInterrupt
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._old[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        """Restore the previous handlers."""
        self._restore()

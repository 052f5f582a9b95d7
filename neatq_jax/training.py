"""The one resumable training loop of every experiment, with reporter hooks.

An experiment is a :class:`Program`: a trainer-state pytree and a ``run_step``
that advances it by one unit (a NEAT generation, or a compiled chunk of tabular
episodes) and returns that step's ``metrics.jsonl`` record. :func:`train` runs it:

1. restore the latest checkpoint (``--resume``) or save the initial state as
   checkpoint 0;
2. step until the program is done or out of steps; after each step the hooks see
   the record (:class:`MetricsHook` appends it to ``metrics.jsonl``,
   :class:`ProgressHook` prints progress), then the state is checkpointed every
   ``checkpoint.every`` steps and always after the last;
3. on SIGINT/SIGTERM, finish the current step, save and raise
   :class:`~neatq_jax.checkpoint.Interrupted`;
4. ``program.finish`` writes the artefacts and the summary; the hooks' ``end``
   runs last (the report).

A step is a pure function of (state, step number), so a resumed run ends
bit-identical to an uninterrupted one except the program's ``wall_time_fields``.

In a multi-process run (:mod:`neatq_jax.distributed`) every process runs this loop
in step; only process 0 has hooks, writes checkpoints and finishes the run, a
resume restores on process 0 and broadcasts the state, and process 0's stop
request stops them all after the same step.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Protocol

import jax
import numpy as np

from neatq_jax import __version__, distributed
from neatq_jax import config as C
from neatq_jax.checkpoint import Checkpointer, GracefulStop, Interrupted, warn
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir


class Program(Protocol):
    """What :func:`train` needs of an experiment."""

    unit: str  # what a step is, plural: "generations", "chunks"
    total: int  # steps of a whole run
    wall_time_fields: tuple[str, ...]  # summary/metrics fields that measure time

    def initial_state(self) -> Any:
        """The trainer state before step 1 (fixed shapes: one restore template)."""

    def run_step(self, state: Any, step: int) -> tuple[Any, dict[str, Any]]:
        """Step number ``step`` (from 1): the new state and its metrics record."""

    def done(self, state: Any) -> bool:
        """Whether the run is over before ``total`` (e.g. solved)."""

    def describe(self, step: int, state: Any) -> str:
        """How far a restored run had got, in words."""

    def note(self, record: dict[str, Any]) -> str:
        """A short progress note about one step's record."""

    def bar(self, step: int, state: Any) -> tuple[int, int, str]:
        """``(done, total, unit)`` for the progress bar after ``step`` steps."""

    def checkpoint_meta(self, state: Any) -> dict[str, Any]:
        """Extra JSON fields of a checkpoint's metadata."""

    def finish(self, state: Any, steps: int, timing: dict[str, float]
               ) -> dict[str, Any]:
        """Write the artefacts; return the summary (``timing``: wall and compile
        seconds of the whole run)."""


class SolvingGenerations:
    """The bookkeeping of a :class:`Program` that runs ``self.total`` generations
    and stops when ``state["solution"]["generation"]`` is set (NEAT, NEAT+Q)."""

    unit = "generations"
    total: int

    def done(self, state: dict[str, Any]) -> bool:
        """Solved."""
        return bool(int(state["solution"]["generation"]))

    def describe(self, step: int, state: dict[str, Any]) -> str:
        """``g/G generations``."""
        return f"{step}/{self.total} generations"

    def checkpoint_meta(self, state: dict[str, Any]) -> dict[str, Any]:
        """The solving generation, if any."""
        return {"solved_generation": int(state["solution"]["generation"]) or None}

    def bar(self, step: int, state: dict[str, Any]) -> tuple[int, int, str]:
        """Generations."""
        return step, self.total, "generations"


class Hook:
    """A reporter on the loop (neat-python's ``BaseReporter``); override any."""

    def start(self, program: Program, step: int, state: Any) -> None:
        """Training begins (or resumes) after ``step`` steps, at ``state``."""

    def after_step(self, program: Program, step: int, state: Any,
                   record: dict[str, Any]) -> None:
        """Step ``step`` finished with ``record`` (before its checkpoint)."""

    def end(self, program: Program, summary: dict[str, Any]) -> None:
        """The run finished and its summary is written."""


class MetricsHook(Hook):
    """Appends each step's record to ``metrics.jsonl``."""

    def __init__(self, run: RunDir):
        self.run = run

    def after_step(self, program, step, state, record):
        """One JSON line per step."""
        self.run.append_metrics(record)


class ProgressHook(Hook):
    """A progress bar or line per step (:class:`~neatq_jax.progress.Progress`)."""

    def __init__(self, progress: Progress):
        self.progress = progress

    def start(self, program, step, state):
        """Begin the bar (in the program's own units)."""
        done, total, unit = program.bar(step, state)
        self.progress.start(total, unit, done)

    def after_step(self, program, step, state, record):
        """Update the bar with the program's note."""
        self.progress.update(program.bar(step, state)[0], program.note(record))

    def end(self, program, summary):
        """End the bar's line."""
        self.progress.finish()


# JAX reports how long it traces, lowers and compiles each program, when each
# ends; the wall time they cover is this process's compile time (a
# persistent-cache hit skips the compile). Programs may compile on two threads at
# once (the trainer's background compile), so overlapping spans count once.
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_compiled: dict[str, Any] = {"spans": [], "listening": False}
_lock = threading.Lock()


def _on_event(name: str, seconds: float, **_: Any) -> None:
    if name in _COMPILE_EVENTS:
        end = time.perf_counter()
        with _lock:
            _compiled["spans"].append((end - seconds, end))


def covered_seconds(spans: list[tuple[float, float]]) -> float:
    """Length of the union of the ``(start, end)`` time spans."""
    total, reach = 0.0, -float("inf")
    for start, end in sorted(spans):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def compile_seconds() -> float:
    """Wall seconds JAX spent compiling in this process (overlaps once) since
    :func:`compile_seconds` was first called (it starts listening then)."""
    with _lock:
        if not _compiled["listening"]:
            jax.monitoring.register_event_duration_secs_listener(_on_event)
            _compiled["listening"] = True
        return covered_seconds(_compiled["spans"])


class Clock:
    """Wall and compile time of a run across its sessions (resumes)."""

    def __init__(self):
        self.compile0 = compile_seconds()
        self.start = time.perf_counter()
        self.prior_wall = self.prior_compile = 0.0
        self.counting = True

    def wall(self) -> float:
        """Seconds of the whole run so far, earlier sessions included."""
        here = time.perf_counter() - self.start if self.counting else 0.0
        return self.prior_wall + here

    def compile(self) -> float:
        """Compile seconds of the whole run so far (trace, lower, compile)."""
        here = compile_seconds() - self.compile0 if self.counting else 0.0
        return self.prior_compile + here


def _save(ckpt: Checkpointer, clock: Clock, program: Program, step: int, state: Any,
          force: bool = False) -> bool:
    """Checkpoint ``state`` as ``step`` if due (or ``force``); process 0 only."""
    if not distributed.is_primary():
        return False
    extra = {"compile_time_s": clock.compile(), **program.checkpoint_meta(state)}
    return ckpt.save(step, state, wall_time_s=clock.wall(), extra=extra, force=force)


def _begin(ckpt: Checkpointer, clock: Clock, program: Program, state: Any, *,
           resume: bool, force: bool, progress: Progress) -> tuple[int, Any]:
    """Restore the latest checkpoint (``resume``) or save ``state`` as step 0."""
    if resume and ckpt.unstarted():
        progress.message("neatq: no checkpoint yet (the run stopped before its "
                         "first): starting it over")
        resume = False
    if not resume:
        _save(ckpt, clock, program, 0, state, force=True)
        return 0, state
    step, template = 0, state
    if distributed.is_primary():
        restored = ckpt.resume(state, force=force, last_step=program.total,
                               unit=program.unit)
        clock.prior_wall = restored.metadata["wall_time_s"]
        clock.prior_compile = restored.metadata["extra"].get("compile_time_s", 0.0)
        progress.message(f"neatq: resuming from checkpoint {restored.step} "
                         f"({program.describe(restored.step, restored.state)})")
        _warn_other_jax(restored.metadata.get("jax_version"))
        step, state = restored.step, restored.state
    if distributed.multi():
        step = int(distributed.broadcast(np.int32(step)))
        state = distributed.broadcast_like(state, template)
    return step, state


def _warn_other_jax(saved: str | None) -> None:
    """One warning line if the checkpoint was saved by another jax release."""
    if saved is not None and saved != jax.__version__:
        warn(f"the checkpoint was saved with jax {saved} and this is jax "
             f"{jax.__version__}: the resumed run will not be bit-identical to one "
             "that ran through (XLA's rounding changes between releases)")


def versions() -> dict[str, str]:
    """The releases a run was made with (summary.json's ``versions``)."""
    return {"neatq_jax": __version__, "jax": jax.__version__,
            "jaxlib": jax.lib.__version__}


def _more(program: Program, step: int, state: Any) -> bool:
    """Whether the run has steps left to train."""
    return step < program.total and not program.done(state)


def _stop_signal(stop: GracefulStop) -> int | None:
    """The signal that stops the run now (process 0's, in a multi-process run)."""
    if not distributed.multi():
        return stop.signum
    signum = int(distributed.broadcast(np.int32(stop.signum or 0)))
    return signum or None


def train(program: Program, cfg: C.Config, run: RunDir, progress: Progress, *,
          resume: bool = False, force: bool = False,
          hooks: list[Hook] | None = None) -> dict[str, Any]:
    """Run ``program`` to its end into ``run``; return the summary it wrote.

    ``hooks`` default to metrics and progress; ``resume`` continues from the
    latest good checkpoint, ``force`` accepts a config other than the saved one.
    """
    if hooks is None:
        hooks = [MetricsHook(run), ProgressHook(progress)]
    if not distributed.is_primary():
        hooks = []
    clock = Clock()
    state = program.initial_state()
    with Checkpointer(run, cfg) as ckpt, GracefulStop() as stop:
        step, state = _begin(ckpt, clock, program, state, resume=resume,
                             force=force, progress=progress)
        # A resume of a finished run only rewrites its outputs: no training
        # happens, so the run's times stay those of its training.
        clock.counting = _more(program, step, state)

        def interrupt(signum: int) -> Interrupted:
            _save(ckpt, clock, program, step, state, force=True)
            return Interrupted(signum, run.path,
                               f"after {program.describe(step, state)}")

        for hook in hooks:
            hook.start(program, step, state)
        while _more(program, step, state):
            if signum := _stop_signal(stop):  # arrived before this step
                raise interrupt(signum)
            state, record = program.run_step(state, step + 1)
            step += 1
            record["wall_time_s"] = clock.wall()
            for hook in hooks:
                hook.after_step(program, step, state, record)
            if signum := _stop_signal(stop):
                raise interrupt(signum)
            # The step that ends the run is always saved (it holds the record).
            _save(ckpt, clock, program, step, state, force=program.done(state))
        _save(ckpt, clock, program, step, state, force=True)
    timing = {"wall_time_s": clock.wall(), "compile_time_s": clock.compile()}
    if not distributed.is_primary():
        return {}  # process 0 finishes the run
    progress.message(f"neatq: trained {program.describe(step, state)}; evaluating "
                     "the result and writing the run's files")
    summary = program.finish(state, step, timing)
    summary = {**summary, **timing, "versions": versions(),
               "wall_time_fields": list(program.wall_time_fields)}
    run.write_json("summary.json", summary)
    for hook in hooks:
        hook.end(program, summary)
    return summary


def train_config(cfg: C.Config, experiment: Any, run: RunDir,
                 progress: Progress | None = None, **kwargs: Any) -> dict[str, Any]:
    """Train a resolved, validated config of ``experiment`` (from
    :func:`neatq_jax.experiments.load`) into ``run``; return the summary."""
    progress = progress or Progress(quiet=True)
    return train(experiment.program(cfg, run, progress), cfg, run, progress,
                 **kwargs)

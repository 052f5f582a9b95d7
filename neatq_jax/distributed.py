"""One run over several processes or hosts, with ``jax.distributed``.

Every process runs the same training program. The selection groups of a NEAT+Q
generation (and the tabular learners) are split over the devices of all
processes; after each generation every process gathers the whole result, so NEAT
reproduction runs identically everywhere. Only process 0 writes the run
directory and its checkpoints; a resume restores on process 0 and broadcasts the
state. What crosses the network per generation: the inputs (the population, a few
KB to MB) and the gathered result (learned weights ``[P, N, N]``, per-individual
records and the groups' solution traces).

Processes find each other through three environment variables (or
:func:`launch_local` sets them for ``neatq train --processes N``):

- ``NEATQ_COORDINATOR``: ``host:port`` of process 0's coordinator;
- ``NEATQ_NUM_PROCESSES``: how many processes in all;
- ``NEATQ_PROCESS_ID``: this process's index, 0 … N − 1.

On a CPU the collectives are gloo's (``jax_cpu_collectives_implementation``).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import jax
import numpy as np

from neatq_jax import config as C

ENV_COORDINATOR = "NEATQ_COORDINATOR"
ENV_PROCESSES = "NEATQ_NUM_PROCESSES"
ENV_PROCESS_ID = "NEATQ_PROCESS_ID"
ENV_LAUNCHER = "NEATQ_LAUNCHER_PID"  # set by launch_local: the launcher's pid
MAX_PROCESSES = 256
# What gloo prints on stdout (file descriptor 1) as it connects, once per process.
_GLOO_CONNECTED = re.compile(rb"\[Gloo\] Rank \d+ is connected to \d+ peer ranks")


def settings() -> tuple[str, int, int] | None:
    """``(coordinator, processes, process id)`` from the environment, or None.

    Raises ConfigError on values that cannot work.
    """
    coordinator = os.environ.get(ENV_COORDINATOR)
    if not coordinator:
        return None
    try:
        count = int(os.environ.get(ENV_PROCESSES, ""))
        index = int(os.environ.get(ENV_PROCESS_ID, ""))
    except ValueError:
        raise C.ConfigError(f"{ENV_PROCESSES} and {ENV_PROCESS_ID} must be integers "
                            f"when {ENV_COORDINATOR} is set") from None
    if not 1 <= count <= MAX_PROCESSES or not 0 <= index < count:
        raise C.ConfigError(f"{ENV_PROCESSES}={count}, {ENV_PROCESS_ID}={index}: need "
                            f"1 <= processes <= {MAX_PROCESSES} and 0 <= id < "
                            "processes")
    if ":" not in coordinator:
        raise C.ConfigError(f"{ENV_COORDINATOR}={coordinator!r}: expected host:port")
    return coordinator, count, index


def initialize() -> bool:
    """Join the run described by the environment (before any JAX computation);
    True if this is a multi-process run."""
    found = settings()
    if found is None or found[1] == 1:
        return False
    coordinator, count, index = found
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # With the caller's whole traceback in a program's locations (jax's default),
    # two processes that reach one collective from different lines (process 0
    # shares the config it wrote, the others wait for it) hang in it for ever on
    # jax 0.12.1 with gloo (0.10.2 and 0.11.2 do not). Only the innermost frame,
    # the same line of this module on every process, is kept.
    jax.config.update("jax_include_full_tracebacks_in_locations", False)
    jax.distributed.initialize(coordinator, count, index)
    return True


def native_stdout_to_stderr() -> None:
    """Keep what native libraries print off this process's stdout, which holds
    ``neatq train``'s one JSON line.

    gloo prints "[Gloo] Rank N is connected to M peer ranks ..." on file
    descriptor 1 as it connects. Python's ``sys.stdout`` moves to a duplicate of
    the original stdout, and descriptor 1 becomes a pipe whose lines go on to
    stderr, gloo's connection lines left out. Call once, before the first
    collective.
    """
    sys.stdout.flush()
    original = os.dup(1)
    read_end, write_end = os.pipe()
    os.dup2(write_end, 1)
    os.close(write_end)
    sys.stdout = os.fdopen(original, "w", buffering=1, encoding=sys.stdout.encoding,
                           errors=sys.stdout.errors)
    threading.Thread(target=_native_lines_to_stderr, args=(read_end,),
                     daemon=True).start()


def _native_lines_to_stderr(fd: int) -> None:
    """Copy the lines of pipe ``fd`` to stderr, except gloo's connection lines."""
    with os.fdopen(fd, "rb") as pipe:
        for line in pipe:
            if not _GLOO_CONNECTED.match(line):
                os.write(2, line)


def shutdown() -> None:
    """Leave the run together: returns once every process has called it, so
    process 0 (which hosts the coordinator) exits only after the others left."""
    jax.distributed.shutdown()


def secondary() -> bool:
    """Whether the environment makes this process one of a run other than
    process 0 (read without JAX, so also after a failed or finished run)."""
    return os.environ.get(ENV_COORDINATOR) is not None and os.environ.get(
        ENV_PROCESS_ID, "0").strip() not in ("", "0")


def is_primary() -> bool:
    """Whether this process writes the run directory (process 0)."""
    return jax.process_index() == 0


def multi() -> bool:
    """Whether this run spans several processes."""
    return jax.process_count() > 1


def global_inputs(args: tuple, shardings: Any) -> tuple:
    """Host copies of ``args`` (identical on every process) as global arrays laid
    out as ``shardings``; typed PRNG keys travel as key data."""

    def one(x, sharding):
        if sharding is None:  # an input the program does not read
            return x
        if jax.dtypes.issubdtype(getattr(x, "dtype", None), jax.dtypes.prng_key):
            data = one(jax.random.key_data(x), sharding)
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding,
                                            lambda index: host[index])

    return jax.tree.map(one, args, shardings, is_leaf=lambda x: x is None)


def gather(tree: Any) -> Any:
    """Every process's full copy of global arrays (numpy)."""
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def broadcast(tree: Any) -> Any:
    """Process 0's ``tree`` on every process."""
    if not multi():
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.broadcast_one_to_all(tree)


def broadcast_like(state: Any, template: Any) -> Any:
    """Process 0's ``state`` on every process, each leaf of the type, dtype and
    shape of ``template``'s (sent as raw bytes, so int64 counters survive with x64
    off; jax leaves land committed on the local device)."""
    leaves, treedef = jax.tree.flatten(state)
    kinds = jax.tree.leaves(template)
    hosts = [np.array(x, copy=True, order="C") for x in leaves]  # 0-d stays 0-d
    blob = np.concatenate([h.reshape(-1).view(np.uint8) for h in hosts]
                          or [np.zeros(0, np.uint8)])
    blob = np.asarray(broadcast(blob))
    out, start = [], 0
    for kind, host in zip(kinds, hosts, strict=True):
        size = host.nbytes
        value = blob[start:start + size].view(host.dtype).reshape(host.shape)
        start += size
        out.append(jax.device_put(value, jax.local_devices()[0])
                   if isinstance(kind, jax.Array) else value.copy())
    return jax.tree.unflatten(treedef, out)


def share_text(text: str | None) -> str | None:
    """Process 0's ``text`` on every process (None: process 0 had none)."""
    data = np.frombuffer(text.encode(), np.uint8) if text is not None else None
    size = int(broadcast(np.int32(-1 if data is None else data.size)))
    if size < 0:
        return None
    blob = broadcast(data if data is not None else np.zeros(size, np.uint8))
    return np.asarray(blob, np.uint8).tobytes().decode()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch_local(argv: list[str], processes: int) -> int:
    """``neatq ARGV`` as ``processes`` local processes of one run; their exit code.

    Each process gets an equal share of this machine's cores as host devices
    (``NEATQ_HOST_DEVICES``). Process 0 prints as usual; the others are quiet. A
    Ctrl-C reaches them all (one process group); a SIGTERM sent to this launcher
    goes on to process 0, whose stop request stops them all after the same step;
    if the launcher dies, each process gets a SIGTERM (:func:`follow_launcher`).
    This launcher waits for them.
    """
    cores = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                else (os.cpu_count() or 1))
    base = dict(os.environ)
    # The host-device count is each process's own; other XLA flags carry over.
    # (Imported here: importing _host_devices sets this process's device count.)
    from neatq_jax._host_devices import without_device_count

    base["XLA_FLAGS"] = without_device_count(os.environ.get("XLA_FLAGS", ""))
    base.update({ENV_COORDINATOR: f"127.0.0.1:{_free_port()}",
                 ENV_PROCESSES: str(processes), ENV_LAUNCHER: str(os.getpid()),
                 "NEATQ_HOST_DEVICES": str(max(1, cores // processes))})
    procs: list[subprocess.Popen] = []

    def forward(signum: int, frame: Any) -> None:
        if not procs:  # nothing started yet
            raise SystemExit(128 + signum)
        procs[0].send_signal(signum)

    previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN),
                signal.SIGTERM: signal.signal(signal.SIGTERM, forward)}
    try:
        for index in range(processes):
            env = {**base, ENV_PROCESS_ID: str(index)}
            quiet = ["--quiet"] if index else []
            out = None if index == 0 else subprocess.DEVNULL
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "neatq_jax.cli", *argv, *quiet], env=env,
                stdout=out))
        codes = [p.wait() for p in procs]
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return codes[0] or next((c for c in codes if c), 0)


def follow_launcher(poll_s: float = 0.5) -> None:
    """In a process that :func:`launch_local` started: send this process one
    SIGTERM once the launcher is gone, so that a launcher killed outright
    (SIGKILL, a closed job) does not leave the run training on without it. It
    stops the run as any SIGTERM does: after the step, with a checkpoint.

    A watching thread, not Linux's parent-death signal: with that, both processes
    of a 2-process run died without saving when the launcher was killed (a second
    SIGTERM aborts, so the signal seems to have come more than once)."""
    launcher = os.environ.get(ENV_LAUNCHER)
    if not launcher or ENV_PROCESS_ID not in os.environ:
        return

    def watch() -> None:
        while os.getppid() == int(launcher):
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="neatq-follow-launcher", daemon=True).start()

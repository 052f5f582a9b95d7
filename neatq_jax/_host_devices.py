"""Give the ``neatq`` command one XLA host device per CPU core (imported first).

JAX puts a CPU in one device, and one device runs one loop at a time. NEAT+Q's
selection groups (``neatq.groups``) each run their own loop, so with one host
device per core they run in parallel. XLA reads the flag once, when JAX starts, so
this module must be imported before anything imports JAX. An
``--xla_force_host_platform_device_count`` already in ``XLA_FLAGS`` is respected;
``NEATQ_HOST_DEVICES=N`` picks another count (1 turns the split off), at most
:data:`MAX_HOST_DEVICES`: each host device costs memory (100,000 of them took
2.4 GB before a single array), and more devices than cores only take turns.
"""

from __future__ import annotations

import os
import sys

_FLAG = "--xla_force_host_platform_device_count"
MAX_HOST_DEVICES = 1024


def host_device_count() -> int:
    """Cores this process may run on (``NEATQ_HOST_DEVICES`` overrides)."""
    wanted = os.environ.get("NEATQ_HOST_DEVICES")
    if wanted is not None:
        text = wanted.strip()
        if not (text.isdigit() and 1 <= int(text) <= MAX_HOST_DEVICES):
            sys.stderr.write(
                f"neatq: error: NEATQ_HOST_DEVICES must be a positive integer at "
                f"most {MAX_HOST_DEVICES}, got {wanted!r}\n"
            )
            raise SystemExit(2)
        return int(wanted)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def without_device_count(flags: str) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) without its host-device count, for a
    process that is to choose its own."""
    return " ".join(f for f in flags.split() if not f.startswith(_FLAG))


def configure() -> None:
    """Add the host-device flag to ``XLA_FLAGS`` unless it is already set."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={host_device_count()}".strip()


configure()

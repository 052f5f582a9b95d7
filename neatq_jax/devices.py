"""Splitting independent loops over devices: the mesh, and calls placed on it.

NEAT+Q selection groups and tabular learners are independent loops; each is
split over the devices of a 1-D mesh with ``jax.shard_map`` and no communication.
"""

from __future__ import annotations

from typing import Any

import jax

from neatq_jax import config as C


def _per_process() -> list[list[jax.Device]]:
    """Every process's devices, in process order."""
    by: dict[int, list[jax.Device]] = {}
    for device in jax.devices():
        by.setdefault(device.process_index, []).append(device)
    return [by[p] for p in sorted(by)]


def _share(count: int, per_process: list[list[jax.Device]]) -> int:
    """Devices each process gives the mesh: the most, at most its own, such that
    ``count`` splits evenly over all of them (0: none does)."""
    procs, local = len(per_process), min(len(d) for d in per_process)
    return max((k for k in range(1, local + 1) if count % (k * procs) == 0),
               default=0)


def check_split(count: int, key: str) -> None:
    """In a run over several processes, ``count`` loops (the config's ``key``) must
    split evenly over the processes, so that each holds an equal share (one held
    by no process would run on every one, and the gathered result repeat it);
    ConfigError otherwise."""
    procs = jax.process_count()
    if procs > 1 and not _share(count, _per_process()):
        raise C.ConfigError(f"{key}: {count} cannot be split evenly over "
                            f"{procs} processes; use a multiple of {procs}")


def split_mesh(count: int, axis: str, key: str) -> jax.sharding.Mesh | None:
    """A 1-D mesh named ``axis`` over the most devices that divide ``count``, or
    None when that is one device.

    On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` gives N host
    devices (the ``neatq`` command sets it to the core count). For several hosts,
    call ``jax.distributed.initialize()`` first: the mesh then takes the same number
    of devices from every process (:func:`check_split`, on ``key``).
    """
    check_split(count, key)
    per_process = _per_process()  # one process: the most devices dividing count
    share = _share(count, per_process)
    devices = [d for own in per_process for d in own[:share]]
    return None if len(devices) == 1 else jax.sharding.Mesh(devices, (axis,))


def on_default_device(tree: Any) -> Any:
    """``tree``'s arrays committed to the default device.

    A jit caches one program per argument placement, and "committed" (placed by
    ``device_put`` or computed from committed arrays) is part of the placement:
    the trainer commits its state once, so generation 2 reuses generation 1's
    programs.
    """
    return jax.device_put(tree, jax.local_devices()[0])


def side_device() -> jax.Device:
    """The process's last local device (its first when it has one): where work
    that runs beside the default device's, such as NEAT's reproduction beside
    the greedy test, gets a core of its own."""
    return jax.local_devices()[-1]


def call_placed(compiled: Any, *args: Any) -> Any:
    """Run an AOT-``compiled`` call with ``args`` moved to the layout it was compiled
    for; its results come back on the default device.

    A compiled call accepts its inputs only in that layout, and its results span
    the mesh; the code around it (NEAT, checkpoints, scoring) keeps everything on
    one device. On a CPU the moves are copies between host devices. In a
    multi-process run (:mod:`neatq_jax.distributed`) the mesh spans every
    process's devices: each process supplies its shards from its own identical
    copy of the inputs, and gets the whole result back.
    """
    from neatq_jax import distributed

    if distributed.multi():  # inputs from every process's copy; results gathered
        placed = distributed.global_inputs(args, compiled.input_shardings[0])
        return on_default_device(distributed.gather(compiled(*placed)))
    placed = jax.device_put(args, compiled.input_shardings[0])
    return on_default_device(compiled(*placed))

"""Machine description printed beside every benchmark figure, and ``neatq train``
in a fresh process, timed as a user's run."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty where there is none)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    return fields


def machine_info() -> dict[str, object]:
    """CPU model, family and widest SIMD, cores, RAM, jax/jaxlib versions and device
    count of this machine. Family and SIMD tell hosts apart where a VM masks the
    model name (an "AMD EPYC" of family 26 with AVX-512 ran the walker engine about
    twice as fast as earlier ones)."""
    import jax
    import jaxlib

    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    simd = next((isa for isa in ("avx512f", "avx2", "avx", "sse4_2") if isa in flags),
                None)
    ram_gib = None
    try:
        pages = os.sysconf("SC_PHYS_PAGES")
        ram_gib = round(os.sysconf("SC_PAGE_SIZE") * pages / 2**30, 1)
    except (ValueError, OSError):
        pass
    return {
        "cpu": info.get("model name") or platform.processor() or platform.machine(),
        "cpu_family": info.get("cpu family"),
        "cpu_model": info.get("model"),
        "simd": simd,
        "cores": os.cpu_count(),
        "ram_gib": ram_gib,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(),
        "devices": jax.device_count(),
    }


def print_machine() -> None:
    """Print :func:`machine_info` as one line."""
    info = machine_info()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()))


def own_cache_env() -> dict[str, str]:
    """This environment without a JAX compilation cache of its own, so that
    ``NEATQ_CACHE_DIR`` decides, as for a user (else "cold" could be warm)."""
    return {k: v for k, v in os.environ.items()
            if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}


def train_process(config: str, seed: int, cache: str, out: Path,
                  overrides: Sequence[str] = ()) -> dict:
    """``neatq train`` in a fresh process with the compilation cache ``cache``;
    its summary, with the whole process's wall time as ``process_s``."""
    env = {**own_cache_env(), "NEATQ_CACHE_DIR": cache}
    sets = [x for o in overrides for x in ("--set", o)]
    command = [sys.executable, "-m", "neatq_jax.cli", "train", config, "--seed",
               str(seed), "--out", str(out), "--quiet", "--force", "--no-report", *sets]
    t0 = time.perf_counter()
    with subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True) as child:
        try:
            _, stderr = child.communicate()
        except KeyboardInterrupt:
            # Ctrl-C reached the child too: wait while it saves a checkpoint and
            # stops (subprocess.run would kill it; a second SIGINT would abort it).
            child.wait()
            raise
    wall = time.perf_counter() - t0
    if child.returncode:
        raise SystemExit(stderr)
    return {**json.loads((out / "summary.json").read_text()), "process_s": wall}

"""Machine description printed beside every benchmark figure."""

from __future__ import annotations

import os
import platform


def machine_info() -> dict[str, object]:
    """CPU model, cores, RAM, jax/jaxlib versions and device count of this machine."""
    import jax
    import jaxlib

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    ram_gib = None
    try:
        pages = os.sysconf("SC_PHYS_PAGES")
        ram_gib = round(os.sysconf("SC_PAGE_SIZE") * pages / 2**30, 1)
    except (ValueError, OSError):
        pass
    return {
        "cpu": cpu,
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

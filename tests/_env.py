"""Environments for the subprocesses of tests that pick their own device count."""

import os

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def env_with_host_devices(count: int | None = None) -> dict[str, str]:
    """This process's environment with ``count`` XLA host devices (None: the
    subprocess decides, e.g. from ``NEATQ_HOST_DEVICES``). The suite's other
    XLA flags (conftest's fast compile) are kept, so runs compared with each other
    are still compiled alike."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if not f.startswith(DEVICE_COUNT_FLAG)]
    if count is not None:
        flags.append(f"{DEVICE_COUNT_FLAG}={count}")
    return {**os.environ, "XLA_FLAGS": " ".join(flags)}

"""Environments for the subprocesses of tests that pick their own device count."""

import os

from neatq_jax._host_devices import without_device_count


def env_with_host_devices(count: int | None = None) -> dict[str, str]:
    """This process's environment with ``count`` XLA host devices (None: the
    subprocess decides, e.g. from ``NEATQ_HOST_DEVICES``). The suite's other
    XLA flags (conftest's fast compile) are kept, so runs compared with each other
    are still compiled alike."""
    flags = without_device_count(os.environ.get("XLA_FLAGS", ""))
    if count is not None:
        flags = f"{flags} --xla_force_host_platform_device_count={count}".strip()
    return {**os.environ, "XLA_FLAGS": flags}

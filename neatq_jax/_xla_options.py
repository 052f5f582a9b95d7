"""XLA compile options that the installed jaxlib accepts (no JAX import).

XLA rejects an option it does not know: as a ``compiler_options`` entry every
compile then fails, and in ``XLA_FLAGS`` the process aborts when JAX starts. So
options that jaxlib releases have dropped are passed only to the releases that
have them. This module reads jaxlib's version from its package metadata, so it
can run before anything imports JAX (the test suite sets ``XLA_FLAGS`` from it).
"""

from __future__ import annotations

import re
from importlib import metadata

# The switch for XLA's CPU fusion emitters exists up to jaxlib 0.11.0 and was
# removed in 0.11.1 (checked on 0.10.2, 0.11.0, 0.11.1, 0.11.2, 0.12.0, 0.12.1).
_LAST_WITH_EMITTER_SWITCH = (0, 11, 0)


def jaxlib_release(version: str | None = None) -> tuple[int, ...]:
    """``(major, minor, micro)`` of ``version``, by default the installed jaxlib's."""
    if version is None:
        try:
            version = metadata.version("jaxlib")
        except metadata.PackageNotFoundError:  # a source build without metadata
            return (999,)
    return tuple(int(part) for part in re.findall(r"\d+", version)[:3])


def fast_compile_options(version: str | None = None) -> dict[str, int | bool]:
    """Options that compile large, rarely run programs quickly, for ``version``.

    LLVM's optimisations (backend level 0 turns them off) triple the compile time
    of NEAT's bookkeeping, and XLA's CPU fusion emitters double it again, where
    jaxlib still has the switch for them.
    """
    options: dict[str, int | bool] = {"xla_backend_optimization_level": 0}
    if jaxlib_release(version) <= _LAST_WITH_EMITTER_SWITCH:
        options["xla_cpu_use_fusion_emitters"] = False
    return options


def as_xla_flags(options: dict[str, int | bool]) -> str:
    """``options`` as ``XLA_FLAGS`` text: ``--xla_backend_optimization_level=0``."""
    return " ".join(f"--{name}={str(value).lower()}" for name, value in options.items())

"""Test-wide JAX settings: strict dtype and rank promotion, as equinox's tests do.

Silent broadcasting or float64 upcasts in padded tensors then fail loudly. The
tests and the ``neatq`` subprocesses they start share one compilation cache in a
temporary directory, not the user's ``~/.cache``.
"""

import gc
import os
import tempfile

import neatq_jax._host_devices  # noqa: F401  (one host device per core, as neatq)
from neatq_jax._xla_options import as_xla_flags, fast_compile_options

# The tests compile hundreds of small programs and run each briefly, so XLA's
# backend optimisation (LLVM -O3) costs more than it saves: the test process and
# every `neatq` process a test starts (they inherit XLA_FLAGS) compile at level 0,
# which about halves the suite's time. Level 0 can change float results in the last
# bits, so every run a test compares with another is compiled at the same level.
# XLA's newer fusion emitters compile a third slower on CPU, so they are off too
# (where jaxlib still has the switch: see neatq_jax._xla_options).
os.environ["XLA_FLAGS"] = (
    f"{os.environ.get('XLA_FLAGS', '')} {as_xla_flags(fast_compile_options())}"
).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

# One compilation cache for the whole session: both xdist workers (they inherit
# the controller's environment) and every `neatq` subprocess a test starts use it,
# so a program one of them compiled is loaded by the rest. The subprocesses keep
# every program (JAX reads these variables; `neatq` then leaves the cache alone):
# most tests start `neatq` on the same few smoke configs, whose programs compile in
# well under `neatq`'s own 0.5 s threshold. A test that needs a cold or a
# `neatq`-managed cache removes JAX_COMPILATION_CACHE_DIR from its environment.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="neatq-test-xla-cache-"))
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
# The test process itself compiles hundreds of tiny programs that nobody else
# runs: only the larger ones are worth writing.
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


# A worker ends up holding hundreds of compiled programs and their Python
# objects, and each automatic full collection then scans them all (about 0.3 s,
# some thirty times a worker). The objects that exist now (JAX, numpy, the
# package) live to the end anyway: freeze them out of the collector's scans, and
# make full collections ten times rarer. Garbage is still collected.
gc.freeze()
gc.set_threshold(700, 10, 100)


@pytest.fixture(autouse=True)
def _strict_promotion():
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield


# Files that take a minute or more (subprocess runs): xdist hands out work units
# in collection order, so they go first rather than leave one core idle at the end.
HEAVY_FIRST = (
    "tests/test_distributed.py",
    "tests/test_checkpoint_neatq.py",
    "tests/report/",
    "tests/test_bench.py",
    "tests/test_checkpoint_xor.py",
    "tests/faults/",
)


FOLDER_UNITS = ("tests/report/", "tests/faults/")  # folders that are one work unit


def _heaviness(item: pytest.Item) -> int:
    """Rank of ``item``'s file in HEAVY_FIRST (the rest after, in their order)."""
    path = item.nodeid.split("::")[0]
    ranks = [i for i, prefix in enumerate(HEAVY_FIRST) if path.startswith(prefix)]
    return ranks[0] if ranks else len(HEAVY_FIRST)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """One xdist work unit per test file, and one each for tests/report/ and
    tests/faults/, whose files share the session's trained runs (two workers
    would each train them)."""
    for item in items:
        path = item.nodeid.split("::")[0]
        shared = [d for d in FOLDER_UNITS if path.startswith(d)]
        group = shared[0] if shared else path
        item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=_heaviness)  # stable: each file keeps its order

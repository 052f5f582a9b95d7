"""Test-wide JAX settings: strict dtype and rank promotion, as equinox's tests do.

Silent broadcasting or float64 upcasts in padded tensors then fail loudly. The
``neatq`` subprocesses that tests start keep their compilation cache in a
temporary directory, not in the user's ``~/.cache``.
"""

import os
import tempfile

import neatq_jax._host_devices  # noqa: F401  (one host device per core, as neatq)

# The tests compile hundreds of small programs and run each briefly, so XLA's
# backend optimisation (LLVM -O3) costs more than it saves: the test process and
# the `neatq` processes it starts (they inherit XLA_FLAGS) compile at level 0.
# Results may differ from -O3's in the last bits, so every run a test compares
# must come from this setting, which is why it is set for all of them here.
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402
import pytest  # noqa: E402

os.environ.setdefault(
    "NEATQ_CACHE_DIR", tempfile.mkdtemp(prefix="neatq-test-xla-cache-")
)


@pytest.fixture(autouse=True)
def _strict_promotion():
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield

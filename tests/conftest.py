"""Test-wide JAX settings: strict dtype and rank promotion, as equinox's tests do.

Silent broadcasting or float64 upcasts in padded tensors then fail loudly. The
``neatq`` subprocesses that tests start keep their compilation cache in a
temporary directory, not in the user's ``~/.cache``.
"""

import os
import tempfile

import neatq_jax._host_devices  # noqa: F401  (one host device per core, as neatq)

# The tests compile hundreds of small programs and run each briefly, so XLA's
# backend optimisation (LLVM -O3) costs more than it saves: this process compiles
# at level 0 (a third less test time). XLA reads its flags once, when the backend
# starts; they are then restored, so the `neatq` processes that tests start
# compile and run as users' do. Level 0 can change float results in the last bits,
# so a test that compares a run of this process with one of a subprocess gives the
# subprocess NEATQ_TEST_XLA_FLAGS (tests/test_checkpoint.py).
_USER_FLAGS = os.environ.get("XLA_FLAGS", "")
os.environ["NEATQ_TEST_XLA_FLAGS"] = (
    f"{_USER_FLAGS} --xla_backend_optimization_level=0".strip())
os.environ["XLA_FLAGS"] = os.environ["NEATQ_TEST_XLA_FLAGS"]

import jax  # noqa: E402
import pytest  # noqa: E402

jax.devices()  # the backend starts here, with the flags above
os.environ["XLA_FLAGS"] = _USER_FLAGS

os.environ.setdefault(
    "NEATQ_CACHE_DIR", tempfile.mkdtemp(prefix="neatq-test-xla-cache-")
)


@pytest.fixture(autouse=True)
def _strict_promotion():
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield

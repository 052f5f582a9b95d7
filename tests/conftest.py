"""Test-wide JAX settings: strict dtype and rank promotion, as equinox's tests do.

Silent broadcasting or float64 upcasts in padded tensors then fail loudly. The
``neatq`` subprocesses that tests start keep their compilation cache in a
temporary directory, not in the user's ``~/.cache``.
"""

import os
import tempfile

import jax
import pytest

os.environ.setdefault(
    "NEATQ_CACHE_DIR", tempfile.mkdtemp(prefix="neatq-test-xla-cache-")
)


@pytest.fixture(autouse=True)
def _strict_promotion():
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield

"""Test-wide JAX settings: strict dtype and rank promotion, as equinox's tests do.

Silent broadcasting or float64 upcasts in padded tensors then fail loudly.
"""

import jax
import pytest


@pytest.fixture(autouse=True)
def _strict_promotion():
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield

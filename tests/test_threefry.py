"""The unrolled Threefry lowering: the same bits as JAX's, without its loops."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.random import threefry_2x32

from neatq_jax import _threefry as T

# Random123's known-answer test for Threefry-2x32 with 20 rounds (kat_vectors):
# key, counter, output.
KEY = (0x13198A2E, 0x03707344)
COUNT = (0x243F6A88, 0x85A308D3)
EXPECTED = (0xC4923A9C, 0x483DF7A0)


def _draws(key: jax.Array) -> tuple[jax.Array, ...]:
    """A uniform block like the engine's noise, split keys and odd-length bits."""
    return (jax.random.uniform(key, (64, 2, 50)),
            jax.random.key_data(jax.random.split(key, 7)),
            jax.random.bits(jax.random.fold_in(key, 3), (1001,)))


def test_known_answer_vector():
    u32 = np.uint32
    out = T.threefry2x32_unrolled(*(jnp.asarray([v], u32) for v in KEY + COUNT))
    chex.assert_trees_all_equal(tuple(int(x[0]) for x in out), EXPECTED)
    with T.unrolled():
        hashed = jax.jit(lambda k, c: threefry_2x32(k, c))(
            jnp.asarray(KEY, u32), jnp.asarray(COUNT, u32))
    chex.assert_trees_all_equal(tuple(int(x) for x in hashed), EXPECTED)


def test_unrolled_programs_draw_the_same_bits_without_loops():
    key = jax.random.key(42)
    rolled = jax.jit(lambda k: _draws(k)).lower(key).compile()
    unrolled = T.UnrolledJit(lambda k: _draws(k)).lower(key).compile()
    assert " while(" in rolled.as_text()  # JAX's CPU lowering outside the scope
    assert " while(" not in unrolled.as_text()
    chex.assert_trees_all_equal(unrolled(key), rolled(key))
    chex.assert_trees_all_equal(T.UnrolledJit(lambda k: _draws(k))(key), rolled(key))

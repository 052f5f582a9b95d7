"""XLA options by jaxlib release (neatq_jax._xla_options)."""

import jax
import jax.numpy as jnp
import pytest

from neatq_jax._xla_options import as_xla_flags, fast_compile_options, jaxlib_release
from neatq_jax.genome.evolve import FAST_COMPILE

EMITTERS = "xla_cpu_use_fusion_emitters"


@pytest.mark.parametrize(
    ("version", "has_switch"),
    [("0.10.2", True), ("0.11.0", True), ("0.11.1", False), ("0.12.1", False),
     ("0.12.0.1", False), ("1.0.0rc1", False)],
)
def test_the_emitters_switch_goes_only_to_releases_that_have_it(version, has_switch):
    options = fast_compile_options(version)
    assert options["xla_backend_optimization_level"] == 0
    assert (EMITTERS in options) == has_switch


def test_release_parsing_and_flag_text():
    assert jaxlib_release("0.12.0.1") == (0, 12, 0)
    assert jaxlib_release() == jaxlib_release(jax.lib.__version__)
    assert as_xla_flags({"xla_backend_optimization_level": 0, EMITTERS: False}) == (
        "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")


def test_the_installed_jaxlib_accepts_the_fast_compile_options():
    # An option this jaxlib does not know fails the compile (INVALID_ARGUMENT).
    compiled = jax.jit(lambda x: x * 2).lower(jnp.ones(3)).compile(
        compiler_options=FAST_COMPILE)
    assert float(compiled(jnp.ones(3))[0]) == 2.0

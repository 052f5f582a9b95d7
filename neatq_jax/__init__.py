"""neatq_jax: NEAT+Q and the 2007 torso-biped thesis experiments as one JAX program."""

__version__ = "0.1.0"

"""The configs that ship with neatq_jax: ``neatq train NAME`` finds them by name.

Installed, this folder is the package ``neatq_jax.configs`` (see pyproject.toml),
so ``neatq train walker_neatq`` works from any directory.
"""

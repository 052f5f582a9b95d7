"""Observation scaling (neatq_jax.neatq.observe): the modes and the running merge."""

import jax.numpy as jnp
import numpy as np

from neatq_jax.neatq import observe as O


def test_bounds_and_clip_map_to_unit_range_and_pass_infinite_entries():
    scaling = O.ObsScaling("bounds", (-2.0, -np.inf, 0.0), (2.0, np.inf, 10.0))
    obs = jnp.asarray([[-2.0, 7.0, 0.0], [3.0, -9.0, 5.0]], jnp.float32)
    got = np.asarray(O.scale(obs, scaling, O.initial_stats(3)))
    np.testing.assert_allclose(got, [[-1.0, 7.0, -1.0], [1.0, -9.0, 0.0]])
    assert O.scale(obs, O.NO_SCALING, O.initial_stats(3)) is obs


def test_running_statistics_merge_like_numpy_and_standardise():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, (n, 2)).astype(np.float32) for n in (50, 7, 200)]
    stats = O.initial_stats(2)
    for b in batches:
        sums = O.accumulate(O.empty_sums(2), jnp.asarray(b), jnp.ones(len(b), bool))
        stats = O.merge(stats, sums)
    every = np.concatenate(batches)
    assert float(stats.count) == len(every)
    np.testing.assert_allclose(stats.mean, every.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.m2 / stats.count, every.var(0), rtol=1e-4)
    # Masked rows count for nothing.
    skip = O.accumulate(O.empty_sums(2), jnp.ones((4, 2)), jnp.zeros(4, bool))
    assert float(skip.count) == 0 and float(jnp.abs(skip.total).max()) == 0
    scaling = O.ObsScaling("running", clip=3.0)
    z = np.asarray(O.scale(jnp.asarray(every), scaling, stats))
    assert np.all(np.abs(z) <= 1.0) and abs(z.mean()) < 0.05
    np.testing.assert_allclose(z.std(0), 1 / 3, rtol=0.1)  # unit z-scores / clip

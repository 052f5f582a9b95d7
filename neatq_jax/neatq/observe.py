"""Observation scaling: how a task's observations become network inputs.

NEAT's sigmoid networks want inputs of order 1. The package's own tasks scale
their observations themselves (``mode = "none"``); for other tasks the config
picks one of

- ``"bounds"``: the observation space's bounds where they are finite, mapped to
  [−1, 1] after clipping (infinite entries pass through unchanged);
- ``"clip"``: the config's ``low``/``high`` per entry, clipped and mapped to [−1, 1];
- ``"running"``: standardised by running mean and variance (clipped at ±``clip``
  standard deviations, then divided by ``clip``). The statistics are part of the
  trainer state: fixed during a generation (so every lane sees one scaling), and
  merged with that generation's observations after it (:func:`merge`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

MODES = ("none", "bounds", "clip", "running")


@dataclasses.dataclass(frozen=True)
class ObsScaling:
    """Static scaling settings; ``low``/``high`` per entry for ``bounds``/``clip``."""

    mode: str = "none"
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    clip: float = 3.0


NO_SCALING = ObsScaling()


class ObsStats(NamedTuple):
    """Running statistics of the raw observations (Chan et al.'s merge form)."""

    count: jax.Array  # float32 []
    mean: jax.Array  # [n_obs]
    m2: jax.Array  # [n_obs] sum of squared deviations


class ObsSums(NamedTuple):
    """One generation's raw-observation sums, accumulated by the engine."""

    count: jax.Array  # float32 []
    total: jax.Array  # [n_obs]
    squares: jax.Array  # [n_obs]


def initial_stats(n_obs: int) -> ObsStats:
    """No observations yet: mean 0, variance 1 (inputs pass through at first)."""
    return ObsStats(jnp.float32(0.0), jnp.zeros((n_obs,), jnp.float32),
                    jnp.zeros((n_obs,), jnp.float32))


def empty_sums(n_obs: int) -> ObsSums:
    """Zero sums."""
    zeros = jnp.zeros((n_obs,), jnp.float32)
    return ObsSums(jnp.float32(0.0), zeros, zeros)


def scale(obs: jax.Array, scaling: ObsScaling, stats: ObsStats) -> jax.Array:
    """Network inputs ``[..., n_obs]`` from raw observations ``[..., n_obs]``."""
    if scaling.mode == "none":
        return obs
    def per_entry(x):  # [n_obs] → obs's shape (rank promotion made explicit)
        return jnp.broadcast_to(jnp.asarray(x, obs.dtype), obs.shape)

    if scaling.mode == "running":
        var = jnp.where(stats.count > 1, stats.m2 / jnp.maximum(stats.count, 1.0), 1.0)
        z = (obs - per_entry(stats.mean)) / per_entry(jnp.sqrt(var + 1e-8))
        return jnp.clip(z, -scaling.clip, scaling.clip) / scaling.clip
    low = np.asarray(scaling.low, np.float32)
    high = np.asarray(scaling.high, np.float32)
    finite = np.isfinite(low) & np.isfinite(high) & (high > low)
    lo = per_entry(np.where(finite, low, -1.0))
    hi = per_entry(np.where(finite, high, 1.0))
    mapped = (jnp.clip(obs, lo, hi) - lo) / (hi - lo) * 2.0 - 1.0
    return jnp.where(per_entry(finite), mapped, obs)


def accumulate(sums: ObsSums, obs: jax.Array, live: jax.Array) -> ObsSums:
    """Add the rows of ``obs [L, n_obs]`` where ``live [L]``."""
    w = live.astype(jnp.float32)[:, None]
    return ObsSums(sums.count + jnp.sum(live, dtype=jnp.float32),
                   sums.total + jnp.sum(w * obs, 0),
                   sums.squares + jnp.sum(w * obs * obs, 0))


def merge(stats: ObsStats, sums: ObsSums) -> ObsStats:
    """Running statistics after one generation's ``sums``."""
    n = jnp.maximum(sums.count, 1.0)
    mean_b = sums.total / n
    m2_b = jnp.maximum(sums.squares - n * mean_b**2, 0.0)
    total = stats.count + sums.count
    delta = mean_b - stats.mean
    frac = sums.count / jnp.maximum(total, 1.0)
    return ObsStats(
        total,
        stats.mean + delta * frac,
        stats.m2 + m2_b + delta**2 * stats.count * frac,
    )

"""Shared by the NEAT+Q benchmarks: one engine generation, compiled and timed."""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.devices import call_placed
from neatq_jax.neatq import observe
from neatq_jax.tasks import base
from neatq_jax.tasks import pendulum as P

_RUN = jax.jit(NQ.run_groups, static_argnums=(3, 5, 6, 7, 8, 10))
_MERGE = jax.jit(NQ.merge_groups, static_argnums=1)


class NoSuccess(base.Task):
    """A task with its success test removed: a generation then plays its whole
    episode budget (the work the thesis' timings measure)."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.num_actions = inner.num_actions
        self.trace_fields = inner.trace_fields

    def __hash__(self) -> int:
        return hash(("no-success", self.inner))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, NoSuccess) and other.inner == self.inner

    @property
    def default_params(self) -> Any:
        return self.inner.default_params

    def reset_env(self, key, params):
        return self.inner.reset_env(key, params)

    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = self.inner.step_env(key, state, action,
                                                                   params)
        return obs, state, reward, terminated, {k: v for k, v in info.items()
                                                if k != "success"}

    def is_truncated(self, state, params):
        return self.inner.is_truncated(state, params)

    def max_steps(self, params) -> int:
        return self.inner.max_steps(params)

    def trace(self, state, info):
        return self.inner.trace(state, info)


def pendulum_task() -> P.PendulumTask:
    """The NEAT+Q pendulum of the thesis text (20 s episodes from rest)."""
    return P.PendulumTask(P.make_params(variant="neatq"))


def time_generation(neat: G.NeatParams, cfg: NQ.EngineConfig, task: Any,
                    hp: NQ.Hyper | None = None, seed: int = 0) -> dict:
    """Compile and time one generation of NEAT+Q on a fresh population."""
    hp = NQ.hyper() if hp is None else hp
    params = task.default_params
    spec = base.episode_spec(task, params)
    pop = G.init(jax.random.key(seed), neat).population
    stats = observe.initial_stats(spec.n_obs)
    mesh = NQ.group_mesh(cfg.groups)
    t0 = time.perf_counter()
    compiled = _RUN.lower(pop, jax.random.key(1), hp, task, params, spec, cfg, neat,
                          observe.NO_SCALING, stats, mesh).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    # As the trainer runs it: the groups, then their merge on one device.
    res = jax.block_until_ready(_MERGE(call_placed(
        compiled, pop, jax.random.key(seed + 2), hp, params, stats), cfg.fitness))
    run_s = time.perf_counter() - t0
    # How far one generation of TD learning moved each network's weights.
    moved = jnp.abs(res.weights - jax.vmap(G.dense_weights)(pop)).max(axis=(1, 2))
    c = res.counts
    return {
        "dw_median": float(jnp.median(moved)),
        "dw_max": float(moved.max()),
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": int(c.env_steps),
        "episodes": int(c.episodes),
        "utilisation": int(c.env_steps) / int(c.lane_steps),
        "result": res,
    }

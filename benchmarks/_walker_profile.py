"""Where a NEAT+Q walker lane-step's time goes (used by neatq_walker.py --profile).

Each phase of the engine's loop step (neatq_jax/neatq/engine.py) runs alone in a
compiled loop of ``steps`` iterations over one selection group's lanes, on a
population taken from a real run: the walker's transition (physics), the forward
pass, the TD update, the whole act phase (physics, ε-greedy, trace, selects) and
the whole step (everything, switching included). Times are per lane-step; the
phases overlap a little in the whole step, which is what a generation runs.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp

from neatq_jax import genome as G
from neatq_jax.neatq import engine as E
from neatq_jax.tasks import base


def _timed(fn, carry, repeats: int = 3) -> float:
    """Best seconds of ``fn(carry)`` after a compile call."""
    jax.block_until_ready(fn(carry))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(carry))
        best = min(best, time.perf_counter() - t0)
    return best


def phase_loops(s: E.Setup, steps: int) -> dict[str, Any]:
    """One jitted loop per phase, each over ``steps`` iterations of the carry."""

    def loop(body):
        return jax.jit(lambda c: jax.lax.fori_loop(0, steps, lambda i, c: body(c), c))

    def physics(c: E.Carry) -> E.Carry:
        lanes = c.lanes
        keys = jax.random.split(jax.random.key(0), s.n_lanes)
        act = (c.k + jnp.arange(s.n_lanes, dtype=jnp.int32)) % s.spec.num_actions
        obs, env, *_ = jax.vmap(lambda k, st, a: base.transition(
            s.task, k, st, a, s.params))(keys, lanes.env, act)
        return c._replace(lanes=lanes._replace(env=env, obs=obs), k=c.k + 1)

    def forward(c: E.Carry) -> E.Carry:
        fwd, _, q = E._forward(s, c.lanes)
        # Fold the outputs back in so the pass is not optimised away.
        obs = c.lanes.obs + 1e-9 * jnp.sum(q, -1, keepdims=True)
        return c._replace(lanes=c.lanes._replace(obs=obs), k=c.k + 1)

    def learn(c: E.Carry) -> E.Carry:
        q = jnp.full((s.n_lanes, s.spec.num_actions), 0.5, jnp.float32)
        lanes = c.lanes._replace(pending=jnp.ones_like(c.lanes.pending))
        lanes, _ = E._learn(s, lanes, c.indiv, q)
        return c._replace(lanes=lanes, k=c.k + 1)

    def act(c: E.Carry) -> E.Carry:
        fwd, y_out, q = E._forward(s, c.lanes)
        lanes, _ = E._act(s, c.lanes, fwd, y_out, q, jnp.ones((s.n_lanes,), bool),
                          c.noise, c.k)
        # Keep the lanes mid-episode so every iteration acts.
        lanes = lanes._replace(ended=c.lanes.ended, bad=c.lanes.bad,
                               length=c.lanes.length)
        return c._replace(lanes=lanes, k=c.k + 1)

    return {"physics": loop(physics), "forward": loop(forward), "td": loop(learn),
            "act": loop(act), "step": loop(lambda c: E._step(s, c))}


def profile(program: Any, pop: G.Population, steps: int = 2000) -> dict[str, float]:
    """Microseconds per lane-step of each phase, on ``program``'s first group of
    ``pop`` (a population of the run, shapes as the config's)."""
    cfg = program.engine
    group = jax.tree.map(lambda x: x[: x.shape[0] // cfg.groups], pop)
    n_lanes = cfg.num_lanes(program.neat.pop_size) // cfg.groups
    s, k_first = E._setup(group, jax.random.key(0), program.hp, program.task,
                          program.params, program.spec, cfg, program.neat,
                          program.setup.scaling, program._obs0(), n_lanes)
    carry = E._init_carry(s, jax.vmap(G.dense_weights)(group), k_first)
    loops = phase_loops(s, steps)
    lane_steps = steps * n_lanes
    out = {name: 1e6 * _timed(fn, carry) / lane_steps for name, fn in loops.items()}
    out["lanes"] = n_lanes
    return out

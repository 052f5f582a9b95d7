"""Frozen networks: episodes with no learning, greedy or ε-greedy (SPEC §4).

- :func:`policy_rollout`: one network's episode, step by step, for a trajectory
  file or an exploring replay;
- :func:`frozen_outcomes`: many greedy episodes at once (networks × starts), only
  their outcomes, in one loop that stops when the last episode ends. The greedy
  success test (``success = "greedy"``), ``neatq evaluate --perturb`` and the
  summaries use it.

Both use the engine's forward pass and success test, so a network that passes
here passes in :mod:`.engine` and vice versa.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from neatq_jax.genome import network as net
from neatq_jax.genome.layout import Population
from neatq_jax.genome.params import NeatParams
from neatq_jax.neatq import observe
from neatq_jax.neatq.engine import epsilon_greedy, forward_net
from neatq_jax.neatq.params import Hyper
from neatq_jax.tasks import base


class Frozen(NamedTuple):
    """Static facts of a frozen evaluation (a jit static argument)."""

    task: Any
    spec: base.EpisodeSpec
    neat: NeatParams
    scaling: observe.ObsScaling = observe.NO_SCALING


class Outcome(NamedTuple):
    """How frozen episodes went, each ``[B]``."""

    success: jax.Array  # bool: met the task's test
    ret: jax.Array  # float32 return
    length: jax.Array  # int32 steps taken


def _q(fz: Frozen, w, kind, iters, obs, stats) -> jax.Array:
    """Raw action outputs ``[A]`` of one network on a raw observation."""
    y = forward_net(w, kind, observe.scale(obs, fz.scaling, stats), iters, fz.neat)
    out0 = fz.neat.n_inputs + 1
    return y[out0 : out0 + fz.spec.num_actions]


def _succeeded(fz: Frozen, info: dict, ended: jax.Array, ret: jax.Array,
               hp: Hyper) -> jax.Array:
    """The task's own test, or an episode ending with return ≥ target_return."""
    if fz.spec.has_success:
        return info["success"]
    return ended & (ret >= hp.target_return)


def policy_rollout(
    w: jax.Array, genome: Population, fz: Frozen, params: Any, hp: Hyper,
    key: jax.Array, epsilon: jax.Array,
    stats: observe.ObsStats | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One ε-greedy episode of a frozen network ``w [N, N]`` (no learning).

    Runs one whole episode from a reset drawn from ``key``, exploring with
    probability ``epsilon`` (a scalar; 0 is greedy) with noise from ``key``.
    Returns trace rows ``[T, F]`` (:func:`neatq_jax.tasks.base.trace_row`),
    rewards ``[T]``, a mask ``[T]`` of the steps taken before the episode ended
    (later rows repeat the final state with zero reward), and whether it met the
    success test (bool).
    """
    stats = observe.initial_stats(fz.spec.n_obs) if stats is None else stats
    iters = net.max_iterations(genome, fz.neat.iters_per_connection)
    noise = jax.random.uniform(key, (fz.spec.max_steps, 2))
    keys = jax.random.split(jax.random.fold_in(key, 1), fz.spec.max_steps + 1)

    def body(carry, xs):
        obs, env, done, ret, won = carry
        u, k = xs
        q = _q(fz, w, genome.node_kind, iters, obs, stats)
        action, _ = epsilon_greedy(q, u[0], u[1], epsilon)
        obs2, env2, reward, term, trunc, info = base.transition(
            fz.task, k, env, action, params)
        row = base.trace_row(fz.task, fz.spec, env2, info, obs2, action, reward)
        live = ~done
        ret2 = ret + jnp.where(live, reward, 0.0)
        ended = term | trunc
        won = won | (live & _succeeded(fz, info, ended, ret2, hp))

        def keep(a, b):
            return jnp.where(done, b, a)

        env2 = jax.tree.map(keep, env2, env)
        return (keep(obs2, obs), env2, done | ended, ret2, won), (
            row, jnp.where(live, reward, 0.0), live)

    obs0, env0 = base.reset(fz.task, keys[0], params)
    start = (obs0, env0, jnp.bool_(False), jnp.float32(0.0), jnp.bool_(False))
    (_, _, _, _, won), (rows, rewards, live) = jax.lax.scan(
        body, start, (noise, keys[1:]))
    return rows, rewards, live, won


def frozen_outcomes(
    ws: jax.Array, kinds: jax.Array, iters: jax.Array, keys: jax.Array,
    fz: Frozen, params: Any, hp: Hyper, stats: observe.ObsStats | None = None,
) -> Outcome:
    """Greedy episodes of frozen networks ``ws [B, N, N]`` (node kinds ``[B, N]``,
    relaxation caps ``[B]``), each from a reset drawn from ``keys [B]``.

    One loop steps every episode until the last one ends (or meets the success
    test); finished episodes idle. Returns their :class:`Outcome`.
    """
    stats = observe.initial_stats(fz.spec.n_obs) if stats is None else stats
    obs0, env0 = jax.vmap(lambda k: base.reset(fz.task, k, params))(keys)
    b = ws.shape[0]

    def cond(c):
        return (c[0] < fz.spec.max_steps) & ~jnp.all(c[3])

    def body(c):
        t, obs, env, done, out = c
        q = jax.vmap(lambda w, kd, it, o: _q(fz, w, kd, it, o, stats))(
            ws, kinds, iters, obs)
        action = jnp.argmax(q, -1).astype(jnp.int32)
        step_keys = jax.vmap(lambda k: jax.random.fold_in(k, t + 1))(keys)
        obs2, env2, reward, term, trunc, info = jax.vmap(
            lambda k, s, a: base.transition(fz.task, k, s, a, params))(
            step_keys, env, action)
        live = ~done
        ret = out.ret + jnp.where(live, reward, 0.0)
        finite = jnp.isfinite(reward) & jnp.all(jnp.isfinite(obs2), -1)
        ended = term | trunc | ~finite
        won = live & finite & _succeeded(fz, info, ended, ret, hp)

        def keep(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), b, a)

        out = Outcome(out.success | won, ret,
                      out.length + live.astype(jnp.int32))
        return (t + 1, keep(obs2, obs), jax.tree.map(keep, env2, env),
                done | ended | won, out)

    zero = Outcome(jnp.zeros((b,), jnp.bool_), jnp.zeros((b,), jnp.float32),
                   jnp.zeros((b,), jnp.int32))
    start = (jnp.int32(0), obs0, env0, jnp.zeros((b,), jnp.bool_), zero)
    return jax.lax.while_loop(cond, body, start)[-1]

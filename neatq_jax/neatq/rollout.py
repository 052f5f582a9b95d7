"""Frozen networks: episodes with no learning, greedy or ε-greedy (SPEC §4).

- :func:`policy_rollout`: one network's episode, step by step, for a trajectory
  file or an exploring replay;
- :func:`frozen_outcomes`: many greedy episodes at once (networks × starts), only
  their outcomes, played by a fixed number of lanes that each start the next
  episode when theirs ends. The greedy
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
    # Concurrent episodes of frozen_outcomes. Fewer lanes idle less behind the
    # longest episode, more share each step's fixed cost; 32 was within 1.25× of
    # the best of 8-1000 lanes on a generation's 500 networks and on
    # `evaluate --perturb 1000` (benchmarks/frozen_lanes.py).
    lanes: int = 32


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


class _FrozenLanes(NamedTuple):
    """The frozen loop's carry: per lane ``[L, ...]``, outcomes per episode."""

    episode: jax.Array  # int32 the lane's episode, B when idle
    t: jax.Array  # int32 steps it has taken
    obs: jax.Array  # [L, n_obs]
    env: Any
    ret: jax.Array  # float32 its return so far
    started: jax.Array  # int32 episodes handed out
    out: Outcome  # [B] outcomes, written when an episode ends


def frozen_outcomes(
    ws: jax.Array, kinds: jax.Array, iters: jax.Array, keys: jax.Array,
    fz: Frozen, params: Any, hp: Hyper, stats: observe.ObsStats | None = None,
) -> Outcome:
    """Greedy episodes of frozen networks ``ws [B, N, N]`` (node kinds ``[B, N]``,
    relaxation caps ``[B]``), each from a reset drawn from ``keys [B]``.

    ``min(B, fz.lanes)`` lanes play them: a lane whose episode ends (or meets the
    success test) starts the next one, so the lane-steps are about the episodes'
    own steps, not B times the longest episode's, and the loop stops when the last
    ends. Each episode takes the steps it would take alone
    (tests/neatq/test_rollout.py); as the forward pass is batched by lane, a
    return can differ from a one-lane-per-episode batch in its last float bit.
    Returns their :class:`Outcome` ``[B]``.
    """
    stats = observe.initial_stats(fz.spec.n_obs) if stats is None else stats
    b, n_lanes = ws.shape[0], min(ws.shape[0], fz.lanes)
    # Every start is drawn up front and a refill gathers it: the refill runs at
    # every step, and a reset there would cost L resets a step.
    obs0, env0 = jax.vmap(lambda k: base.reset(fz.task, k, params))(keys)

    def load(lanes: _FrozenLanes, new: jax.Array) -> _FrozenLanes:
        """Lanes ``new [L]`` start episode ``started + rank`` (idle past B)."""
        ep = lanes.started + jnp.cumsum(new) - 1
        ep = jnp.where(new, jnp.minimum(ep, b), lanes.episode)
        src = jnp.minimum(ep, b - 1)

        def pick(starts, old):
            fresh = starts[src]
            return jnp.where(new.reshape(new.shape + (1,) * (old.ndim - 1)), fresh,
                             old)

        return lanes._replace(
            episode=ep, t=jnp.where(new, 0, lanes.t), obs=pick(obs0, lanes.obs),
            env=jax.tree.map(pick, env0, lanes.env), ret=jnp.where(new, 0.0, lanes.ret),
            started=jnp.minimum(lanes.started + new.sum(), b))

    def step(lanes: _FrozenLanes) -> _FrozenLanes:
        """One greedy step on every lane; ended episodes' outcomes written."""
        # The networks are gathered by episode each step, not carried per lane:
        # a carried copy would be rewritten (L × N × N) at every step's refill.
        ep = jnp.minimum(lanes.episode, b - 1)
        q = jax.vmap(lambda w, kd, it, o: _q(fz, w, kd, it, o, stats))(
            ws[ep], kinds[ep], iters[ep], lanes.obs)
        action = jnp.argmax(q, -1).astype(jnp.int32)
        step_keys = jax.vmap(jax.random.fold_in)(keys[ep], lanes.t + 1)
        obs, env, reward, term, trunc, info = jax.vmap(
            lambda k, s, a: base.transition(fz.task, k, s, a, params))(
            step_keys, lanes.env, action)
        ret = lanes.ret + reward
        finite = jnp.isfinite(reward) & jnp.all(jnp.isfinite(obs), -1)
        ended = term | trunc | ~finite | (lanes.t + 1 >= fz.spec.max_steps)
        won = finite & _succeeded(fz, info, term | trunc | ~finite, ret, hp)
        done = (ended | won) & (lanes.episode < b)
        at = jnp.where(done, lanes.episode, b)  # b: dropped
        out = Outcome(lanes.out.success.at[at].set(won, mode="drop"),
                      lanes.out.ret.at[at].set(ret, mode="drop"),
                      lanes.out.length.at[at].set(lanes.t + 1, mode="drop"))
        lanes = lanes._replace(t=lanes.t + 1, obs=obs, env=env, ret=ret, out=out,
                               episode=jnp.where(done, b, lanes.episode))
        return load(lanes, done)

    zero = Outcome(jnp.zeros((b,), jnp.bool_), jnp.zeros((b,), jnp.float32),
                   jnp.zeros((b,), jnp.int32))
    lanes = _FrozenLanes(
        episode=jnp.arange(n_lanes, dtype=jnp.int32),
        t=jnp.zeros((n_lanes,), jnp.int32), obs=obs0[:n_lanes],
        env=jax.tree.map(lambda x: x[:n_lanes], env0),
        ret=jnp.zeros((n_lanes,), jnp.float32), started=jnp.int32(n_lanes),
        out=zero)
    return jax.lax.while_loop(lambda x: (x.episode < b).any(), step, lanes).out

"""Frozen networks (neatq_jax.neatq.rollout): ε-greedy replays and batched greedy
episodes agree with each other and with the task."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tasks import Countdown, Params, biased_population

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.tasks import base
from neatq_jax.tasks import pendulum as P

NEAT = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=1, n_max=8, c_max=9)
TASK = P.PendulumTask(P.make_params(variant="neatq"))
FROZEN = NQ.Frozen(TASK, base.episode_spec(TASK, TASK.params), NEAT)
ROLL = jax.jit(jax.vmap(NQ.policy_rollout, (None, None, None, None, None, 0, 0)),
               static_argnums=2)


@pytest.fixture(scope="module")
def plus_tmax():
    """A network whose greedy action is always +Tmax (bias → first output)."""
    genome = G.make_genome(NEAT, [], [(0, 2, 3, 8.0, True)])
    return genome, G.dense_weights(genome)


def test_policy_rollout_explores_at_rate_epsilon(plus_tmax):
    genome, w = plus_tmax
    keys = jax.random.split(jax.random.key(3), 16)
    eps = jnp.array([0.0] + [0.3] * 15, jnp.float32)
    rows, rewards, live, won = ROLL(w, genome, FROZEN, TASK.params, NQ.hyper(), keys,
                                    eps)
    chex.assert_shape(rows, (16, TASK.params.max_steps, len(FROZEN.spec.trace_fields)))
    assert bool(jnp.all(live)) and not bool(jnp.any(won))  # +Tmax alone never lifts it
    torque = np.asarray(rows[..., FROZEN.spec.trace_fields.index("torque")])
    assert np.all(torque[0] == 20.0)
    off = np.mean(torque[1:] != 20.0)
    assert 0.17 < off < 0.23, off  # 0.3 · 2/3 = 0.2 over 4,635 steps
    assert not np.array_equal(torque[1], torque[2])  # each key its own noise
    # The action column is the action taken; the reward column the reward.
    action = np.asarray(rows[..., -2])
    np.testing.assert_array_equal(action[0], 0)
    np.testing.assert_allclose(np.asarray(rows[..., -1]), np.asarray(rewards))


def test_frozen_outcomes_equal_greedy_rollouts(plus_tmax):
    genome, w = plus_tmax
    pop = G.init(jax.random.key(5), NEAT.replace(pop_size=6, c_max=12)).population
    ws = jax.vmap(G.dense_weights)(pop)
    iters = jax.vmap(G.max_iterations)(pop)
    keys = jax.random.split(jax.random.key(0), 6)
    neat = NEAT.replace(pop_size=6, c_max=12)
    fz = NQ.Frozen(TASK, FROZEN.spec, neat)
    out = jax.jit(NQ.frozen_outcomes, static_argnums=4)(
        ws, pop.node_kind, iters, keys, fz, TASK.params, NQ.hyper())
    for i in range(6):
        genome_i = G.take(pop, i)
        _, rewards, live, won = jax.jit(NQ.policy_rollout, static_argnums=2)(
            ws[i], genome_i, fz, TASK.params, NQ.hyper(), keys[i], jnp.float32(0.0))
        assert int(out.length[i]) == int(live.sum())
        np.testing.assert_allclose(float(out.ret[i]), float(rewards.sum()), rtol=1e-5)
        assert bool(out.success[i]) == bool(won)


def test_frozen_lanes_refill_and_keep_every_episode_outcome():
    # Countdown episodes last 1 + floor(8u) steps; networks alternate between
    # always-action-1 (success at step 3 if the episode lasts that long) and
    # always-action-0 (never). Two lanes play nine episodes, so lanes refill at
    # different steps; the outcomes are those of one lane per episode.
    task = Countdown(Params(max_steps_in_episode=6))
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=1, n_max=8, c_max=9)
    nets = [biased_population(neat, [0.0, 1.0, 0.0]),
            biased_population(neat, [1.0, 0.0, 0.0])]
    pop = G.stack([G.take(nets[i % 2], 0) for i in range(9)])
    ws, iters = jax.vmap(G.dense_weights)(pop), jax.vmap(G.max_iterations)(pop)
    keys = jax.random.split(jax.random.key(2), 9)
    spec = base.episode_spec(task, task.params)
    run = jax.jit(NQ.frozen_outcomes, static_argnums=4)
    outs = [run(ws, pop.node_kind, iters, keys, NQ.Frozen(task, spec, neat, lanes=n),
                task.params, NQ.hyper()) for n in (2, 9)]
    chex.assert_trees_all_equal(outs[0], outs[1])
    u = np.asarray(jax.vmap(lambda k: base.reset(task, k, task.params)[1].value)(keys))
    natural = np.minimum(1 + np.floor(8 * u).astype(int), 6)
    takes_1 = np.arange(9) % 2 == 0
    success = takes_1 & (natural >= 3)
    length = np.where(success, 3, natural)
    assert len(set(length)) >= 3, length  # lengths vary, so the refill is tested
    np.testing.assert_array_equal(np.asarray(outs[0].success), success)
    np.testing.assert_array_equal(np.asarray(outs[0].length), length)
    np.testing.assert_allclose(np.asarray(outs[0].ret), u * length, rtol=1e-6)

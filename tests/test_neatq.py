"""NEAT+Q engine: the TD rules, exploration, annealing, selection and inheritance."""

import os
import subprocess
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.tasks import pendulum as task

HELPER = Path(__file__).with_name("_sharded_generation.py")
SMALL = G.NeatParams(n_inputs=2, n_outputs=2, pop_size=4, n_max=8, c_max=12)
# Slots: 0, 1 inputs; 2 bias; 3, 4 outputs; 5 hidden (id 10).
GENES = [
    (0, 0, 10, 0.5, True),
    (1, 1, 10, -0.3, True),
    (2, 10, 3, 0.8, True),
    (3, 10, 10, 0.2, True),  # self-loop
    (4, 3, 10, 0.1, True),  # recurrent
    (5, 2, 4, 0.4, True),
    (6, 0, 3, 1.5, False),  # disabled
]


def _genome():
    return G.make_genome(SMALL, [10], GENES)


def test_seed_rule_matches_hand_computation():
    genome = _genome()
    w = G.dense_weights(genome)
    mask = NQ._enabled_mask(genome)
    y_old = jnp.asarray([0.3, -0.6, 1.0, 0.7, 0.55, 0.4, 0.0, 0.0], jnp.float32)
    delta, lr, out = 0.05, 0.002, 3
    new, bound = NQ.seed_update(
        w[None],
        mask[None],
        y_old[None],
        jnp.array([out]),
        jnp.array([delta], jnp.float32),
        jnp.array([1]),
        lr,
    )
    new = new[0]
    # The finiteness bound the engine tracks really bounds the change.
    change = float(jnp.max(jnp.abs(new - w)))
    assert 0.0 < change <= float(bound[0]) * (1 + 1e-6)
    # By hand, as the listing's loops do it.
    wn = np.asarray(w, np.float64)
    y = np.asarray(y_old, np.float64)
    d = np.zeros(8)
    d[out] = delta
    wp = wn.copy()
    wp[out, out] = 1.0
    for _ in range(1 + 1):  # hidden nodes + 1
        d = np.array([sum(wp[i, j] * d[j] for j in range(8)) for i in range(8)])
    expected = wn.copy()
    for _, a, b, weight, enabled in GENES:
        i, j = {0: 0, 1: 1, 2: 2, 3: 3, 4: 4, 10: 5}[a], {3: 3, 4: 4, 10: 5}[b]
        if enabled:
            expected[i, j] = weight + lr * d[j] * y[j] * (1 - y[j]) * y[i]
    np.testing.assert_allclose(np.asarray(new), expected, rtol=1e-5, atol=1e-8)
    assert not np.allclose(np.asarray(new), wn)  # the rule did something
    # Written back, the disabled gene keeps its weight; the others learn.
    back = G.write_back_weights(genome, new)
    weights = np.asarray(back.conn_weight)[:7]
    assert weights[6] == pytest.approx(1.5)
    np.testing.assert_allclose(
        weights[:6],
        [
            expected[0, 5],
            expected[1, 5],
            expected[5, 3],
            expected[5, 5],
            expected[3, 5],
            expected[2, 4],
        ],
        rtol=1e-5,
    )


def test_autodiff_matches_finite_differences():
    with jax.enable_x64(True):
        genes = [
            (0, 0, 10, 0.7, True),
            (1, 1, 10, -1.1, True),
            (2, 10, 3, 1.3, True),
            (3, 2, 3, -0.4, True),
            (4, 0, 4, 0.9, True),
            (5, 1, 3, 2.0, False),
        ]
        genome = G.make_genome(SMALL, [10], genes)
        w = G.dense_weights(genome).astype(jnp.float64)
        mask = NQ._enabled_mask(genome)
        obs = jnp.asarray([0.4, -0.8], jnp.float64)
        iters = G.max_iterations(genome)
        target, alpha = 0.9, 0.5
        qp = NQ.QParams(td_update="autodiff", learning_rate=0.1)

        def loss(w):
            y = G.relax(w, genome.node_kind, obs, iters, 1e-12)[0]
            return 0.5 * (target - y[3]) ** 2

        new = NQ.autodiff_update(
            w,
            mask,
            genome.node_kind,
            obs,
            iters,
            jnp.int32(3),
            jnp.float64(target),
            jnp.float64(alpha),
            qp,
            1e-12,
        )
        eps = 1e-6
        fd = np.zeros((8, 8))
        for i, j in zip(*np.nonzero(np.asarray(mask)), strict=True):
            e = jnp.zeros((8, 8), jnp.float64).at[i, j].set(eps)
            fd[i, j] = (loss(w + e) - loss(w - e)) / (2 * eps)
        step = np.asarray(w) - alpha * qp.learning_rate * fd
        np.testing.assert_allclose(np.asarray(new), step, rtol=0, atol=1e-9)
        assert not np.allclose(np.asarray(new), np.asarray(w))
        assert float(new[1, 3]) == 0.0  # disabled link stays out


@pytest.mark.parametrize("jit", [False, True])
def test_policy_rollout_explores_at_rate_epsilon(jit):
    # A network whose greedy action is always +Tmax (bias -> first output, 8):
    # greedy holds +Tmax throughout; at ε a fraction ε·2/3 of steps is not +Tmax.
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=1, n_max=8, c_max=9)
    genome = G.make_genome(neat, [], [(0, 2, 3, 8.0, True)])
    w = G.dense_weights(genome)
    tk = NQ.Task(
        task.reset, task.step_env, task.make_params(variant="neatq"), 3, task.trace
    )
    roll = jax.vmap(NQ.policy_rollout, (None, None, None, None, 0, 0))
    if jit:
        roll = jax.jit(roll, static_argnums=(2, 3))
    keys = jax.random.split(jax.random.key(3), 16)
    eps = jnp.array([0.0] + [0.3] * 15, jnp.float32)
    rows, rewards, live = roll(w, genome, tk, neat, keys, eps)
    chex.assert_shape(rows, (16, tk.params.max_steps, len(task.TRACE_FIELDS)))
    assert bool(jnp.all(live))  # +Tmax alone cannot lift it past 2π
    torque = np.asarray(rows[..., task.TRACE_FIELDS.index("torque")])
    assert np.all(torque[0] == 20.0)
    greedy_rows, _, _ = NQ.greedy_rollout(w, genome, tk, neat)
    # Batched or not, the same episode (XLA may fuse the two a little apart).
    np.testing.assert_allclose(np.asarray(greedy_rows), np.asarray(rows[0]), 1e-5)
    off = np.mean(torque[1:] != 20.0)
    assert 0.17 < off < 0.23, off  # 0.3 · 2/3 = 0.2 over 4,635 steps
    assert not np.array_equal(torque[1], torque[2])  # each key its own noise


def test_epsilon_greedy_and_annealing():
    q = jnp.asarray([0.1, 0.9, 0.3], jnp.float32)
    u = jnp.linspace(0.0, 0.999, 1000, dtype=jnp.float32)
    rng = np.random.default_rng(0)
    u_action = jnp.asarray(rng.uniform(size=1000), jnp.float32)
    taken, greedy = jax.vmap(NQ.epsilon_greedy, (None, 0, 0, None))(q, u, u_action, 0.2)
    assert set(np.asarray(greedy)) == {1}
    explored = np.asarray(u) < 0.2
    assert np.all(np.asarray(taken)[~explored] == 1)
    assert set(np.asarray(taken)[explored]) == {0, 1, 2}
    alpha = NQ.learning_rate_schedule(jnp.asarray([1, 50, 99, 100, 150]), NQ.QParams())
    np.testing.assert_allclose(
        np.asarray(alpha), [0.891, 0.45, 0.009, 0.0, 0.0], rtol=1e-5, atol=1e-7
    )


def _pendulum_run(selection, lamarckian=True, lanes=0, episodes=3, seed=0, pop=8):
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=pop, n_max=10, c_max=24)
    qp = NQ.QParams(
        selection=selection,
        lanes=lanes,
        episodes_per_individual=episodes,
        lamarckian=lamarckian,
    )
    env = task.make_params(variant="neatq", episode_seconds=2.0)
    tk = NQ.Task(task.reset, task.step_env, env, 3, task.trace)
    state = G.init(jax.random.key(seed), neat)
    res = jax.jit(NQ.run_generation, static_argnums=(2, 3, 4))(
        state.population, jax.random.key(seed + 1), tk, neat, qp
    )
    return state.population, res, neat


def test_uniform_gives_every_individual_its_budget():
    _, res, _ = _pendulum_run("uniform", episodes=3)
    np.testing.assert_array_equal(np.asarray(res.episodes), 3)
    assert int(res.episodes_done) == 8 * 3
    assert int(res.nan_episodes) == 0


def test_interval_estimation_favours_high_upper_bounds():
    _, res, _ = _pendulum_run("interval_estimation", lanes=2, episodes=6, pop=12)
    episodes = np.asarray(res.episodes)
    assert episodes.sum() == 12 * 6 and episodes.min() >= 1
    # Every individual got its first pass; the extra episodes went to the best.
    mean = np.asarray(res.mean_return)
    top = episodes > 1  # got more than the first pass
    assert top.any() and not top.all()
    assert mean[top].mean() > mean[~top].mean()
    assert episodes.max() > 6


def test_lamarckian_writes_weights_back_and_darwinian_does_not():
    pop, res, _ = _pendulum_run("uniform")
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    learned = np.asarray(res.weights)
    assert not np.allclose(learned, w0)  # TD learning changed the weights
    lam = NQ.inherit(pop, res, NQ.QParams(lamarckian=True))
    np.testing.assert_allclose(
        np.asarray(jax.vmap(G.dense_weights)(lam)), learned, rtol=1e-6
    )
    dar = NQ.inherit(pop, res, NQ.QParams(lamarckian=False))
    np.testing.assert_array_equal(
        np.asarray(dar.conn_weight), np.asarray(pop.conn_weight)
    )


def test_two_devices_equal_one(tmp_path):
    out = {}
    for n in (1, 2):
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
        path = tmp_path / f"dev{n}.npz"
        subprocess.run(
            [sys.executable, str(HELPER), str(path)],
            env=env,
            check=True,
            timeout=300,
            capture_output=True,
        )
        out[n] = np.load(path)
    assert int(out[1]["devices"]) == 1 and int(out[2]["devices"]) == 2
    assert int(out[1]["mesh_devices"]) == 0 and int(out[2]["mesh_devices"]) == 2
    # A group that finishes early must not wait in a collective for the others.
    assert int(out[2]["collectives"]) == 0
    assert int(out[1]["episodes"].sum()) == 8 * 3
    for field in NQ.GenerationResult._fields:
        np.testing.assert_array_equal(out[1][field], out[2][field], err_msg=field)


def test_groups_select_within_themselves():
    # Two IE groups of 6: each spends exactly its own budget on its own members.
    qp = NQ.QParams(
        selection="interval_estimation", lanes=4, episodes_per_individual=5, groups=2
    )
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=12, n_max=10, c_max=24)
    env = task.make_params(variant="neatq", episode_seconds=2.0)
    tk = NQ.Task(task.reset, task.step_env, env, 3, task.trace)
    pop = G.init(jax.random.key(0), neat).population
    res = jax.jit(NQ.run_generation, static_argnums=(2, 3, 4))(
        pop, jax.random.key(1), tk, neat, qp
    )
    episodes = np.asarray(res.episodes).reshape(2, 6)
    np.testing.assert_array_equal(episodes.sum(1), [30, 30])
    assert episodes.min() >= 1 and episodes.max() > 5
    assert int(res.episodes_done) == 60
    chex.assert_shape(res.weights, (12, 10, 10))


@pytest.mark.parametrize(
    "pop, lanes, groups, message",
    [(12, 4, 5, "not a multiple of groups 5"), (12, 3, 2, "3 lanes cannot be split"),
     (12, 4, 0, "at least 1")],
)
def test_bad_groups_are_refused(pop, lanes, groups, message):
    qp = NQ.QParams(selection="interval_estimation", lanes=lanes, groups=groups)
    with pytest.raises(ValueError, match=message):
        qp.check_groups(pop)


def test_no_retrace_across_generations():
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=8, n_max=10, c_max=24)
    qp = NQ.QParams(selection="uniform", episodes_per_individual=1)
    tk = NQ.Task(
        task.reset,
        task.step_env,
        task.make_params(variant="neatq", episode_seconds=1.0),
        3,
        task.trace,
    )
    traces = []

    def counted(pop, key):
        traces.append(1)  # runs only while tracing
        return NQ.run_generation(pop, key, tk, neat, qp)

    gen = jax.jit(counted)
    state = G.init(jax.random.key(0), neat)
    for g in range(3):
        res = gen(state.population, jax.random.key(g))
        pop = NQ.inherit(state.population, res, qp)
        state, _ = G.tell(state._replace(population=pop), res.fitness, None, neat)
    assert int(state.generation) == 3
    assert len(traces) == 1

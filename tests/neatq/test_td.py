"""TD rules (neatq_jax.neatq.td): the seed backprop rule and autodiff, by hand."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.neatq import td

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


def test_seed_rule_matches_hand_computation():
    genome = G.make_genome(SMALL, [10], GENES)
    w = G.dense_weights(genome)
    mask = NQ.enabled_mask(genome)
    y_old = jnp.asarray([0.3, -0.6, 1.0, 0.7, 0.55, 0.4, 0.0, 0.0], jnp.float32)
    delta, lr, out = 0.05, 0.002, 3
    new, bound = td.seed_update(w[None], mask[None], y_old[None], jnp.array([out]),
                                jnp.array([delta], jnp.float32), jnp.array([1]), lr)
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
    slot = {0: 0, 1: 1, 2: 2, 3: 3, 4: 4, 10: 5}
    for _, a, b, weight, enabled in GENES:
        i, j = slot[a], slot[b]
        if enabled:
            expected[i, j] = weight + lr * d[j] * y[j] * (1 - y[j]) * y[i]
    np.testing.assert_allclose(np.asarray(new), expected, rtol=1e-5, atol=1e-8)
    assert not np.allclose(np.asarray(new), wn)  # the rule did something
    # Written back, the disabled gene keeps its weight; the others learn.
    weights = np.asarray(G.write_back_weights(genome, new).conn_weight)[:7]
    assert weights[6] == pytest.approx(1.5)
    np.testing.assert_allclose(
        weights[:6], [expected[0, 5], expected[1, 5], expected[5, 3], expected[5, 5],
                      expected[3, 5], expected[2, 4]], rtol=1e-5)


def test_autodiff_matches_finite_differences():
    with jax.enable_x64(True):
        genes = [(0, 0, 10, 0.7, True), (1, 1, 10, -1.1, True), (2, 10, 3, 1.3, True),
                 (3, 2, 3, -0.4, True), (4, 0, 4, 0.9, True), (5, 1, 3, 2.0, False)]
        genome = G.make_genome(SMALL, [10], genes)
        w = G.dense_weights(genome).astype(jnp.float64)
        mask = NQ.enabled_mask(genome)
        obs = jnp.asarray([0.4, -0.8], jnp.float64)
        iters = G.max_iterations(genome)
        target, alpha, lr = 0.9, 0.5, 0.1

        def loss(w):
            y = G.relax(w, genome.node_kind, obs, iters, 1e-12)[0]
            return 0.5 * (target - y[3]) ** 2

        new = td.autodiff_update(w, mask, genome.node_kind, obs, iters, jnp.int32(3),
                                 jnp.float64(target), jnp.float64(alpha), lr, 32,
                                 1e-12)
        eps = 1e-6
        fd = np.zeros((8, 8))
        for i, j in zip(*np.nonzero(np.asarray(mask)), strict=True):
            e = jnp.zeros((8, 8), jnp.float64).at[i, j].set(eps)
            fd[i, j] = (loss(w + e) - loss(w - e)) / (2 * eps)
        np.testing.assert_allclose(np.asarray(new), np.asarray(w) - alpha * lr * fd,
                                   rtol=0, atol=1e-9)
        assert not np.allclose(np.asarray(new), np.asarray(w))
        assert float(new[1, 3]) == 0.0  # disabled link stays out


def test_rules_are_init_update_pairs_and_agree_without_hidden_nodes():
    # Without hidden nodes the listing's rule is the exact semi-gradient, so
    # both rules of make_rule give the same step (float32 round-off apart).
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=3, n_max=8, c_max=12)
    pop = G.init(jax.random.key(4), neat).population
    w = jax.vmap(G.dense_weights)(pop)
    iters = jax.vmap(G.max_iterations)(pop)
    obs = jnp.asarray([[0.3, -0.7], [0.9, 0.1], [-0.2, -0.5]], jnp.float32)
    y = jax.vmap(lambda w, k, o, i: G.relax(w, k, o, i)[0])(w, pop.node_kind, obs,
                                                              iters)
    nets = td.LaneNets(w, jax.vmap(NQ.enabled_mask)(pop), pop.node_kind, iters,
                       jnp.zeros((3,), jnp.int32))
    alpha = jnp.asarray([0.9, 0.5, 0.1], jnp.float32)
    target = jnp.asarray([0.2, 0.7, 0.4], jnp.float32)
    slot = jnp.asarray([3, 4, 5], jnp.int32)
    y_a = y[jnp.arange(3), slot]
    err = td.TDError(slot, target, alpha, alpha * (target - y_a))
    hp = NQ.hyper(learning_rate=0.5)
    steps = {}
    # The trace rule's first transition (its trace starts at zero) is the seed rule.
    for name, decay in (("seed", 0.0), ("autodiff", 0.0), ("seed", 0.9)):
        rule = td.make_rule(name, 16, 1e-6, decay)
        memo = rule.init(td.Forward(obs, y), None)
        w_new, bound, _ = rule.update(nets, memo, err, hp)
        steps[name if not decay else "trace"] = w_new
        chex.assert_shape(w_new, w.shape)
        assert np.all(np.asarray(bound) >= np.asarray(jnp.max(jnp.abs(w_new - w),
                                                             (-2, -1))) * 0.999)
    assert not np.allclose(np.asarray(steps["seed"]), np.asarray(w))
    np.testing.assert_allclose(steps["seed"], steps["autodiff"], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(steps["seed"], steps["trace"], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="unknown td_update"):
        td.make_rule("adam", 16, 1e-6)
    with pytest.raises(ValueError, match="needs td_update"):
        td.make_rule("autodiff", 16, 1e-6, 0.5)


def test_trace_rule_adds_the_decayed_earlier_gradients():
    """e ← γλ e + ∇y_a, w ← w + N δ e: a second transition's step is the seed rule's
    plus N δ₂ γλ times the first transition's gradient (by hand, float64)."""
    with jax.enable_x64(True):
        genome = G.make_genome(SMALL, [10], GENES)
        w0 = G.dense_weights(genome).astype(jnp.float64)[None]
        mask = NQ.enabled_mask(genome)[None]
        nets = td.LaneNets(w0, mask, genome.node_kind[None],
                           G.max_iterations(genome)[None], jnp.array([1]))
        y1 = jnp.asarray([[0.3, -0.6, 1.0, 0.7, 0.55, 0.4, 0.0, 0.0]], jnp.float64)
        y2 = jnp.asarray([[-0.2, 0.8, 1.0, 0.6, 0.35, 0.5, 0.0, 0.0]], jnp.float64)
        slot, lr, gamma, decay = jnp.array([3]), 0.5, 0.9, 0.8
        hp = NQ.hyper(learning_rate=lr, gamma=gamma)
        rule = td.make_rule("seed", 16, 1e-6, decay)

        def err(delta):
            d = jnp.asarray([delta], jnp.float64)
            return td.TDError(slot, d, d, d)

        memo = rule.init(td.Forward(None, y1), None)
        w1, _, memo = rule.update(nets, memo, err(0.3), hp)
        memo = rule.init(td.Forward(None, y2), memo)
        w2, bound, memo = rule.update(nets._replace(w=w1), memo, err(-0.2), hp)
        first, _ = td.seed_gradient(w0, y1, slot, jnp.ones(1), jnp.array([1]))
        seed2, _ = td.seed_update(w1, mask, y2, slot, jnp.asarray([-0.2]),
                                  jnp.array([1]), lr)
        want = jnp.where(mask, seed2 + lr * -0.2 * gamma * decay * first, w1)
        np.testing.assert_allclose(np.asarray(w2), np.asarray(want), atol=1e-12)
        assert not np.allclose(np.asarray(want), np.asarray(seed2))  # λ mattered
        assert float(bound[0]) >= float(jnp.max(jnp.abs(w2 - w1))) * 0.999
        assert np.all(np.asarray(memo.trace)[~np.asarray(mask)] == 0.0)

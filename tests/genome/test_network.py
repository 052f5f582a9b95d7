"""Relaxation forward pass against a plain NumPy transcription of the listing."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import parameterized

from neatq_jax.genome import (
    KIND_BIAS,
    KIND_HIDDEN,
    KIND_OUTPUT,
    NeatParams,
    activate,
    dense_weights,
    forward,
    make_genome,
    max_iterations,
    relax,
    stack,
    write_back_weights,
)

PARAMS = NeatParams(n_inputs=3, n_outputs=2, pop_size=8, n_max=12, c_max=40)


def numpy_relax(genome, inputs, threshold=1e-3):
    """The listing's loop over node ids, in float64: outputs and iterations."""
    g = jax.tree.map(np.asarray, genome)
    kind = g.node_kind
    unit = (kind == KIND_OUTPUT) | (kind == KIND_HIDDEN)
    y = np.where(kind == KIND_BIAS, 1.0, np.where(unit, 0.5, 0.0))
    y[: len(inputs)] = inputs
    n_conn = int(g.conn_used.sum())
    no_change, it = 0, 0
    while no_change < len(y) and it < 3 * n_conn:
        it += 1
        old = y.copy()
        s = np.zeros_like(y)
        for c in np.flatnonzero(g.conn_used & g.conn_enabled):
            s[g.conn_dst[c]] += old[g.conn_src[c]] * float(g.conn_weight[c])
        y[unit] = 1.0 / (1.0 + np.exp(-s[unit]))
        no_change = int(np.sum(np.abs(y - old) < threshold))
    return y, it


def random_genome(rng, n_hidden, n_genes, weight_scale=3.0):
    """Random recurrent genome: any node → hidden/output, self-loops, disabled genes."""
    hidden = list(range(PARAMS.n_fixed, PARAMS.n_fixed + n_hidden))
    sources = list(range(PARAMS.n_fixed)) + hidden
    targets = list(range(PARAMS.n_inputs + 1, PARAMS.n_fixed)) + hidden
    pairs = [(a, b) for a in sources for b in targets]
    chosen = rng.choice(len(pairs), size=min(n_genes, len(pairs)), replace=False)
    genes = [
        (
            int(i),
            *pairs[k],
            float(rng.normal() * weight_scale),
            bool(rng.random() < 0.8),
        )
        for i, k in enumerate(chosen)
    ]
    return make_genome(PARAMS, hidden, genes)


def random_genomes(seed, count=12):
    """A list of random genomes of varied size."""
    rng = np.random.default_rng(seed)
    return [
        random_genome(rng, int(rng.integers(0, 6)), int(rng.integers(1, 40)))
        for _ in range(count)
    ], rng


class ForwardTest(parameterized.TestCase):
    """Forward pass and weight write-back."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_matches_numpy_float64(self):
        """Bit-level agreement with the reference in float64, incl. iteration count."""
        genomes, rng = random_genomes(0)
        with jax.enable_x64(True):
            fn = self.variant(
                lambda g, x: relax(dense_weights(g), g.node_kind, x, max_iterations(g))
            )
            for g in genomes:
                g64 = g._replace(conn_weight=g.conn_weight.astype(jnp.float64))
                x = rng.uniform(-1, 1, PARAMS.n_inputs)
                y, it = fn(g64, jnp.asarray(x))
                y_ref, it_ref = numpy_relax(g, x)
                np.testing.assert_allclose(np.asarray(y), y_ref, atol=1e-12)
                self.assertEqual(int(it), it_ref)

    @chex.variants(with_jit=True, without_jit=True)
    def test_vmapped_float32_matches_numpy(self):
        """vmapped float32 forward over a stacked population matches the reference."""
        genomes, rng = random_genomes(1)
        pop = stack(genomes)
        x = rng.uniform(-1, 1, (len(genomes), PARAMS.n_inputs)).astype(np.float32)
        with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
            out = self.variant(jax.vmap(lambda g, v: forward(g, v, PARAMS)))(pop, x)
        self.assertEqual(out.shape, (len(genomes), PARAMS.n_outputs))
        for g, v, o in zip(genomes, x, np.asarray(out), strict=True):
            y_ref, _ = numpy_relax(g, v.astype(np.float64))
            # float32 vs float64 may stop one iteration apart near the 1e-3 test.
            np.testing.assert_allclose(
                o, y_ref[PARAMS.n_inputs + 1 : PARAMS.n_fixed], atol=3e-3
            )

    def test_dense_weights_only_enabled_used(self):
        """Disabled and unused genes add nothing; self-loops land on the diagonal."""
        h = PARAMS.n_fixed
        g = make_genome(
            PARAMS,
            [h],
            [
                (0, 0, 4, 1.5, True),
                (1, 4, 4, -2.0, True),
                (2, 1, h, 3.0, False),
                (3, h, h, 0.7, True),
            ],
        )
        w = np.asarray(dense_weights(g))
        expected = np.zeros((PARAMS.n_max, PARAMS.n_max), np.float32)
        expected[0, 4], expected[4, 4], expected[h, h] = 1.5, -2.0, 0.7
        np.testing.assert_array_equal(w, expected)

    def test_no_connections_leaves_half(self):
        """With 0 genes the cap is 0 iterations: outputs stay at 0.5 (listing)."""
        g = make_genome(PARAMS, [], [])
        out = forward(g, jnp.ones(PARAMS.n_inputs), PARAMS)
        np.testing.assert_array_equal(np.asarray(out), 0.5)

    @chex.variants(with_jit=True, without_jit=True)
    def test_write_back_preserves_disabled(self):
        """Learned W goes into enabled genes only; disabled weights are untouched."""
        genomes, rng = random_genomes(2, count=4)
        fn = self.variant(write_back_weights)
        for g in genomes:
            w = dense_weights(g) + jnp.asarray(
                rng.normal(size=(PARAMS.n_max,) * 2), jnp.float32
            )
            out = fn(g, w)
            live = np.asarray(g.conn_enabled & g.conn_used)
            got, old = np.asarray(out.conn_weight), np.asarray(g.conn_weight)
            np.testing.assert_array_equal(got[~live], old[~live])
            expect = np.asarray(w)[np.asarray(g.conn_src), np.asarray(g.conn_dst)]
            np.testing.assert_array_equal(got[live], expect[live])
            # Round trip: writing back the matrix of the genome itself changes nothing.
            chex.assert_trees_all_equal(fn(g, dense_weights(g)), g)

    def test_activate_outputs_at_output_slots(self):
        """A single input → output link gives sigmoid(w·x) at that output slot."""
        out_slot = PARAMS.n_inputs + 1
        g = make_genome(PARAMS, [], [(0, 2, out_slot, 2.0, True)])
        y = activate(dense_weights(g), g.node_kind, jnp.array([0.0, 0.0, 0.5]), 3)
        np.testing.assert_allclose(
            float(y[out_slot]), 1 / (1 + np.exp(-1.0)), rtol=1e-6
        )
        self.assertEqual(float(y[PARAMS.n_inputs]), 1.0)  # bias

"""Crossover alignment, compatibility distance, structural mutations, innovations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neatq_jax.genome import (
    KIND_HIDDEN,
    GeneSet,
    NeatParams,
    distance,
    make_genome,
    num_genes,
    stack,
)
from neatq_jax.genome import operators as ops
from neatq_jax.genome.innovation import (
    assign_add_conn,
    assign_add_node,
    init_record,
    unique_rank,
)
from neatq_jax.genome.speciation import distance_matrix, speciate

PARAMS = NeatParams(n_inputs=2, n_outputs=1, pop_size=4, n_max=8, c_max=12)
OUT, H1, H2 = 3, 4, 5  # output node id, two hidden node ids

# Stanley's Fig 2.6 style parents. Fitter: genes 0,1,2,3,5,8 ; other: 0,1,2,3,4,6,7,9
FITTER = make_genome(
    PARAMS,
    [H1, H2],
    [
        (0, 0, OUT, 1.0, True),
        (1, 1, OUT, 2.0, False),
        (2, 2, OUT, 3.0, True),
        (3, 1, H1, 4.0, True),
        (5, H1, OUT, 5.0, True),
        (8, 0, H1, 6.0, True),
    ],
)
OTHER = make_genome(
    PARAMS,
    [H1, H2],
    [
        (0, 0, OUT, -1.0, False),
        (1, 1, OUT, -2.0, True),
        (2, 2, OUT, -3.0, True),
        (3, 1, H1, -4.0, True),
        (4, H1, H2, -5.0, True),
        (6, H2, OUT, -6.0, True),
        (7, 2, H1, -7.0, True),
        (9, 2, H2, -8.0, True),
    ],
)


def genes(g):
    """GeneSet of a genome."""
    return GeneSet(g.conn_innov, g.conn_weight, g.conn_used)


def cross(key, multipoint):
    """Crossover of the hand-built parents."""
    return ops.crossover(
        jax.random.uniform(key, (PARAMS.c_max,)),
        FITTER,
        OTHER.conn_innov,
        OTHER.conn_weight,
        OTHER.conn_enabled,
        OTHER.conn_used,
        jnp.bool_(multipoint),
    )


cross_many = jax.jit(jax.vmap(cross, in_axes=(0, None)), static_argnums=1)


def test_crossover_multipoint_inheritance():
    """Child has the fitter parent's genes; matching genes from either parent."""
    children = cross_many(jax.random.split(jax.random.key(0), 64), True)
    f = jax.tree.map(np.asarray, FITTER)
    n = int(num_genes(FITTER))
    c = jax.tree.map(np.asarray, children)
    np.testing.assert_array_equal(
        c.conn_innov, np.broadcast_to(f.conn_innov, c.conn_innov.shape)
    )
    np.testing.assert_array_equal(
        c.conn_src, np.broadcast_to(f.conn_src, c.conn_src.shape)
    )
    np.testing.assert_array_equal(
        c.node_id, np.broadcast_to(f.node_id, c.node_id.shape)
    )
    w = c.conn_weight[:, :n]
    matching = np.array([True, True, True, True, False, False])  # innovs 0 1 2 3 | 5 8
    np.testing.assert_array_equal(w[:, ~matching], np.broadcast_to([5.0, 6.0], (64, 2)))
    # Each matching gene comes whole (weight and enabled) from one parent; both occur.
    from_other = w[:, matching] < 0
    assert from_other.any() and (~from_other).any()
    np.testing.assert_array_equal(
        np.abs(w[:, matching]), np.broadcast_to([1, 2, 3, 4], (64, 4))
    )
    other_enabled = np.array([False, True, True, True])
    fitter_enabled = np.array([True, False, True, True])
    expected_enabled = np.where(from_other, other_enabled, fitter_enabled)
    np.testing.assert_array_equal(c.conn_enabled[:, :4], expected_enabled)


def test_crossover_averaging():
    """Averaging mode: matching weights are the parents' mean, the rest the fitter's."""
    child = jax.tree.map(np.asarray, cross(jax.random.key(3), False))
    np.testing.assert_allclose(child.conn_weight[:6], [0, 0, 0, 0, 5.0, 6.0])
    assert not child.conn_used[6:].any()


def test_distance_hand_built():
    """E, D and W̄ of the hand-built pair, with N = the larger genome's gene count."""
    # Matching 0..3: |Δw| = 2,4,6,8 → W̄ = 5. Fitter max innov 8, other max 9.
    # Other's 9 is excess (E=1); disjoint: fitter 5, 8; other 4, 6, 7 (D=5). N = 8.
    for c1, c2, c3 in [(1.0, 1.0, 0.4), (2.0, 0.5, 1.0)]:
        expected = c1 * 1 / 8 + c2 * 5 / 8 + c3 * 5.0
        for a, b in [(FITTER, OTHER), (OTHER, FITTER)]:
            d = distance(genes(a), genes(b), c1, c2, c3)
            assert float(d) == pytest.approx(expected, rel=1e-6)
    assert float(distance(genes(FITTER), genes(FITTER), 1.0, 1.0, 0.4)) == 0.0


def test_distance_no_matching_genes():
    """Disjoint gene sets: W̄ = 0 and everything is excess/disjoint."""
    a = make_genome(PARAMS, [], [(0, 0, OUT, 1.0, True), (1, 1, OUT, 1.0, True)])
    b = make_genome(PARAMS, [], [(2, 2, OUT, 3.0, True)])
    # a's genes are below b's max → disjoint (2); b's gene 2 is above a's max → E=1.
    assert float(distance(genes(a), genes(b), 1.0, 1.0, 0.4)) == pytest.approx(1.5)


def test_distance_matrix_matches_pairwise():
    """The table-based matrix equals the pairwise formula."""
    pop = stack([FITTER, OTHER, FITTER, OTHER])
    refs = stack([OTHER, FITTER])
    d = distance_matrix(genes(pop), genes(refs), PARAMS)
    for i, a in enumerate([FITTER, OTHER, FITTER, OTHER]):
        for j, b in enumerate([OTHER, FITTER]):
            want = distance(genes(a), genes(b), PARAMS.c1, PARAMS.c2, PARAMS.c3)
            assert float(d[i, j]) == pytest.approx(float(want), rel=1e-6)


def test_add_node_split():
    """Split disables the gene, in-weight 1, out-weight the old weight."""
    g = FITTER
    prop = ops.Proposal(jnp.bool_(True), jnp.bool_(False), jnp.int32(2), jnp.int32(0))
    out = jax.tree.map(
        np.asarray, ops.apply_add_node(g, prop, jnp.int32(42), jnp.int32(10))
    )
    new_slot = PARAMS.n_fixed + 2
    assert out.node_id[new_slot] == 42 and out.node_kind[new_slot] == KIND_HIDDEN
    assert not out.conn_enabled[2]
    np.testing.assert_array_equal(out.conn_innov[6:8], [10, 11])
    np.testing.assert_array_equal(out.conn_src[6:8], [2, new_slot])
    np.testing.assert_array_equal(out.conn_dst[6:8], [new_slot, PARAMS.n_inputs + 1])
    np.testing.assert_array_equal(out.conn_weight[6:8], [1.0, 3.0])
    assert out.conn_used[:8].all() and not out.conn_used[8:].any()


def test_full_genome_skips_and_is_unchanged():
    """No free node or gene slot: the mutation is flagged `full`, nothing changes."""
    tiny = PARAMS.replace(n_max=6, p_add_node=1.0, p_add_conn=1.0)  # 2 hidden slots
    u = jnp.full(PARAMS.c_max, 0.5)
    node = ops.propose_add_node(jnp.float32(0.0), u, FITTER, tiny)
    assert bool(node.full) and not bool(node.valid)
    same = ops.apply_add_node(FITTER, node, jnp.int32(99), jnp.int32(99))
    jax.tree.map(np.testing.assert_array_equal, same, FITTER)
    full_c = PARAMS.replace(c_max=8, p_add_conn=1.0)
    g = make_genome(full_c, [H1, H2], [(i, 0, OUT, 1.0, True) for i in range(8)])
    conn = ops.propose_add_conn(jnp.zeros(2), jnp.full((2, 8), 0.5), g, full_c)
    assert bool(conn.full) and not bool(conn.valid)
    same = ops.apply_add_conn(jnp.float32(0.3), g, conn, jnp.int32(99), full_c)
    jax.tree.map(np.testing.assert_array_equal, same, g)


def test_add_conn_respects_recurrency_and_existing():
    """Without recurrency only pairs outside cycles are proposed; never duplicates."""
    p = PARAMS.replace(p_add_conn=1.0, p_recurrency=0.0)
    propose = jax.vmap(ops.propose_add_conn, in_axes=(0, 0, None, None))
    u_do = jax.random.uniform(jax.random.key(0), (256, 2))
    u_node = jax.random.uniform(jax.random.key(1), (256, 2, PARAMS.n_max))
    props = propose(u_do, u_node, FITTER, p)
    src, dst = np.asarray(props.src), np.asarray(props.dst)
    valid = np.asarray(props.valid)
    assert valid.any()
    existing = {(0, 3), (1, 3), (2, 3), (1, 4), (4, 3), (0, 4)}  # slots
    reachable = {3: {3}, 4: {4, 3}, 5: {5}}  # via enabled genes, incl. itself
    pairs = {(int(a), int(b)) for a, b in zip(src[valid], dst[valid], strict=True)}
    assert not pairs & existing
    assert all(a not in reachable[b] for a, b in pairs)
    assert pairs == {(5, 3), (2, 4), (5, 4), (0, 5), (1, 5), (2, 5), (3, 5), (4, 5)}
    rec = propose(u_do, u_node, FITTER, p.replace(p_recurrency=1.0))
    assert np.any(
        np.asarray(rec.src)[np.asarray(rec.valid)]
        == np.asarray(rec.dst)[np.asarray(rec.valid)]
    )


def test_innovation_record_merges_identical_mutations():
    """Same split → same node id and innovations; same pair → same innovation."""
    record = init_record(10, 4)
    split = jnp.array([3, 7, 3, 5, 7, 3], jnp.int32)
    valid = jnp.array([True, True, True, True, True, False])
    record, node_id, innov_in = assign_add_node(record, split, valid)
    nid, inn = np.asarray(node_id), np.asarray(innov_in)
    assert nid[0] == nid[2] and nid[1] == nid[4] and len({nid[0], nid[1], nid[3]}) == 3
    assert inn[0] == inn[2] and inn[1] == inn[4]
    assert set(nid[:5]) == {4, 5, 6} and set(inn[:5]) == {10, 12, 14}
    assert int(record.next_node_id) == 7 and int(record.next_innovation) == 16
    frm = jnp.array([0, 1, 0, 0], jnp.int32)
    to = jnp.array([3, 3, 3, 4], jnp.int32)
    record, innov = assign_add_conn(record, frm, to, jnp.ones(4, bool))
    i = np.asarray(innov)
    assert i[0] == i[2] and len({i[0], i[1], i[3]}) == 3 and set(i) == {16, 17, 18}
    assert int(record.next_innovation) == 19


def test_unique_rank_ignores_invalid():
    """Invalid entries do not consume ranks."""
    rank, n = unique_rank(
        (jnp.array([5, 5, 2, 9], jnp.int32),), jnp.array([1, 1, 0, 1], bool)
    )
    assert int(n) == 2
    r = np.asarray(rank)
    assert r[0] == r[1] == 0 and r[3] == 1


def _random_gene_sets(rng, count, params):
    """Stacked genomes that keep the initial genes and add random later ones."""
    k0 = params.n_initial_connections
    genomes = []
    for _ in range(count):
        extra = rng.choice(
            np.arange(k0, k0 + 14), size=rng.integers(0, 8), replace=False
        )
        innovs = list(range(k0)) + sorted(int(i) for i in extra)
        genes_ = [(i, 0, OUT, float(rng.normal() * 2), True) for i in innovs]
        genomes.append(make_genome(params, [], genes_))
    return genes(stack(genomes))


def _sequential_speciation(d_ref, d_pop, alive, ident, threshold):
    """The listing's loop: oldest matching species first, founders appended."""
    species = sorted((int(ident[s]), s) for s in np.flatnonzero(alive))
    order = [("ref", s) for _, s in species]
    free = [s for s in range(len(alive)) if not alive[s]]
    out, founded, overflow = [], [], 0
    for i in range(d_pop.shape[0]):

        def dist(entry, i=i):
            """Distance of genome i to a species reference."""
            kind, j = entry
            return d_ref[i, j] if kind == "ref" else d_pop[i, j]

        match = next((e for e in order if dist(e) < threshold), None)
        if match is None and free:
            slot = free.pop(0)
            order.append(("pop", i))
            founded.append(slot)
            out.append(slot)
            continue
        if match is None:
            overflow += 1
            match = min(order, key=dist)
        out.append(match[1] if match[0] == "ref" else out[match[1]])
    return np.array(out), sorted(founded), overflow


@pytest.mark.parametrize("threshold", [3.0, 1.5, 0.9])  # age order, founding, overflow
def test_speciate_matches_sequential_listing(threshold):
    """Batched first-match speciation equals the one-genome-at-a-time loop."""
    params = PARAMS.replace(pop_size=40, s_max=8, c_max=24)
    rng = np.random.default_rng(int(threshold * 100))
    pop = _random_gene_sets(rng, 40, params)
    refs = _random_gene_sets(rng, 8, params)
    alive = np.zeros(8, bool)
    alive[[1, 2, 5]] = True
    ident = rng.permutation(8).astype(np.int32)
    res = jax.jit(speciate, static_argnums=5)(
        pop,
        refs,
        jnp.asarray(alive),
        jnp.asarray(ident),
        jnp.float32(threshold),
        params,
    )
    pairwise = jax.jit(
        jax.vmap(
            jax.vmap(distance, (None, 0, None, None, None)), (0, None, None, None, None)
        )
    )
    d_ref = np.asarray(pairwise(pop, refs, params.c1, params.c2, params.c3))
    d_pop = np.asarray(pairwise(pop, pop, params.c1, params.c2, params.c3))
    want, founded, overflow = _sequential_speciation(
        d_ref, d_pop, alive, ident, threshold
    )
    np.testing.assert_array_equal(np.asarray(res.species_of), want)
    assert sorted(np.flatnonzero(np.asarray(res.founded)).tolist()) == founded
    assert int(res.overflow) == overflow

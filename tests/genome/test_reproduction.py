"""Offspring allocation, selection, culling, elitism, stagnation and refocus."""

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.genome import NeatParams, init, tell
from neatq_jax.genome import reproduction as rep

# Same values as configs/smoke_xor.toml and test_evolve.SMALL: one compile of tell.
PARAMS = NeatParams(n_inputs=2, n_outputs=1, pop_size=40, n_max=8, c_max=16, s_max=8)


@jax.jit
def _allocate_many(share, count):
    """vmapped allocation for many random cases (P fixed by PARAMS.pop_size)."""
    return jax.vmap(lambda s, c: rep.allocate_offspring(s, c, PARAMS.pop_size))(
        share, count
    )


def test_offspring_counts_sum_to_p():
    """Largest remainder: exact sum, within 1 of the quota, nothing for dead species."""
    rng = np.random.default_rng(0)
    cases = 2000
    count = rng.integers(0, 12, (cases, PARAMS.s_max)) * (rng.random((cases, 8)) < 0.7)
    count[:, 0] = np.maximum(count[:, 0], 1)  # at least one live species
    share = rng.exponential(1.0, (cases, 8)) * (rng.random((cases, 8)) < 0.8)
    share[: cases // 10] = 0.0  # all-zero shares fall back to species sizes
    share[cases // 10 : cases // 5] = 0.01  # all stagnant
    share = np.where(count > 0, share, 0.0).astype(np.float32)
    n = np.asarray(_allocate_many(jnp.asarray(share), jnp.asarray(count, jnp.int32)))
    assert (n.sum(axis=1) == PARAMS.pop_size).all()
    assert (n[count == 0] == 0).all() and (n >= 0).all()
    basis = np.where(share.sum(1, keepdims=True) > 0, share, count)
    quota = basis / basis.sum(1, keepdims=True) * PARAMS.pop_size
    assert (np.abs(n - quota) < 1.0 + 1e-4).all()


_sus = jax.jit(rep.sus_rank, static_argnums=2)


def test_sus_rank_is_linear_ranking():
    """An SUS comb of M pointers picks rank r floor or ceil of M·p_r times."""
    for n, m, pressure in [(10, 50, 2.0), (7, 13, 1.5), (1, 4, 2.0), (40, 1000, 1.0)]:
        x = (0.37 + jnp.arange(m, dtype=jnp.float32)) / m
        ranks = np.asarray(_sus(x, jnp.full(m, n, jnp.int32), pressure))
        r = np.arange(n)
        prob = (2 - pressure + 2 * (pressure - 1) * r / max(n - 1, 1)) / n
        if n == 1:
            prob = np.ones(1)
        picks = np.bincount(ranks, minlength=n)
        assert (np.abs(picks - m * prob) <= 1.0 + 1e-3).all(), (n, picks, m * prob)


def _evolved_state(seed=0, generations=4):
    """A state after a few generations on random fitness (structural diversity)."""
    state = init(jax.random.key(seed), PARAMS)
    for g in range(generations):
        fitness = jax.random.uniform(jax.random.key(100 + g), (PARAMS.pop_size,))
        state, _ = tell(state, fitness, None, PARAMS)
    return state


@jax.jit
def _one_reproduction(state, fitness):
    """The steps of `tell` up to the offspring, exposing the intermediates."""
    count, mean, best = rep.species_summary(fitness, state.species_of, PARAMS.s_max)
    _, share, _, _ = rep.stagnation_and_refocus(
        state.species, count, mean, best, PARAMS
    )
    n_off = rep.allocate_offspring(share, count, PARAMS.pop_size)
    sel = rep.select_parents(
        jax.random.key(1), fitness, state.species_of, count, n_off, PARAMS
    )
    kids, _, _ = rep.make_offspring(
        jax.random.key(2), state.population, fitness, sel, state.innovation, PARAMS
    )
    return count, n_off, sel, kids


def test_elitism_culling_and_blocks():
    """Champions of species with >= 5 members are copied bit-for-bit; culled members
    never parent; offspring blocks follow the allocation."""
    state = _evolved_state()
    fitness = jax.random.uniform(jax.random.key(7), (PARAMS.pop_size,))
    count, n_off, sel, kids = _one_reproduction(state, fitness)
    f, sp = np.asarray(fitness), np.asarray(state.species_of)
    count, n_off = np.asarray(count), np.asarray(n_off)
    parents = jax.tree.map(np.asarray, state.population)
    kids = jax.tree.map(np.asarray, kids)
    start = np.cumsum(n_off) - n_off
    elite = np.asarray(sel.elite)
    assert (count >= 5).any()
    for k in np.flatnonzero(n_off):
        members = np.flatnonzero(sp == k)
        if count[k] >= 5:
            champ = members[np.argmax(f[members])]
            j = start[k]
            assert elite[j] and np.asarray(sel.parent1)[j] == champ
            for field in kids._fields:
                np.testing.assert_array_equal(
                    getattr(kids, field)[j], getattr(parents, field)[champ]
                )
        block = slice(start[k], start[k] + n_off[k])
        if count[k] > 5:
            n_kill = int(np.floor(0.2 * count[k]))
            culled = set(members[np.argsort(f[members], kind="stable")[:n_kill]])
            for parent in (
                np.asarray(sel.parent1)[block],
                np.asarray(sel.parent2)[block],
            ):
                assert not culled & set(parent.tolist())
        assert set(sp[np.asarray(sel.parent1)[block]]) <= {k}
    assert elite.sum() == int(((count >= 5) & (n_off >= 1)).sum())


_stagnation = jax.jit(lambda *a: rep.stagnation_and_refocus(*a, PARAMS))


def test_stagnation_and_refocus():
    """Flat max for 15 generations → tiny share; flat top for 20 → only top 2 remain."""
    species = rep.empty_species(PARAMS)
    species = species._replace(alive=species.alive.at[:4].set(True))
    count = jnp.array([5, 5, 5, 5, 0, 0, 0, 0], jnp.int32)
    mean = jnp.array([1.0, 2.0, 3.0, 4.0, 0, 0, 0, 0])
    flat = jnp.array([5.0, 6.0, 7.0, 8.0, 0, 0, 0, 0])
    stagnant_seen, refocus_seen, shares = [], [], []
    for g in range(22):
        # species 0 and the top species 3 stay flat; 1 and 2 keep improving.
        best = flat.at[1].add(0.1 * g).at[2].add(0.05 * g)
        species, share, n_stag, refocus = _stagnation(species, count, mean, best)
        stagnant_seen.append(int(n_stag))
        refocus_seen.append(bool(refocus))
        shares.append(np.asarray(share[:4]))
    assert stagnant_seen[:14] == [0] * 14 and stagnant_seen[14] == 2
    np.testing.assert_allclose(shares[14], [0.01, 2.0, 3.0, 0.01])
    # The top species (3) is flat for its 20th generation at g = 19: refocus keeps
    # the two best by max (3: 8.0, then 2: 7.95); species 1 (7.9) gets 0.01 too.
    assert refocus_seen.index(True) == 19
    np.testing.assert_allclose(shares[19], [0.01, 0.01, 3.0, 0.01])
    # At g = 21 species 1 (8.1) leads and is improving: no refocus any more.
    assert not refocus_seen[21]


def test_nan_fitness_is_counted_and_kept_out():
    """NaN / inf / negative fitness become 0, are counted, and records stay finite."""
    state = init(jax.random.key(0), PARAMS)
    fitness = jnp.ones(PARAMS.pop_size).at[0].set(jnp.nan).at[1].set(jnp.inf)
    fitness = fitness.at[2].set(-3.0)
    state, metrics = tell(state, fitness, None, PARAMS)
    assert int(metrics["nonfinite_fitness"]) == 2
    assert int(metrics["negative_fitness"]) == 1
    assert np.isfinite(np.asarray(state.species.max_hist)).all()
    assert np.isfinite(float(metrics["mean_fitness"]))

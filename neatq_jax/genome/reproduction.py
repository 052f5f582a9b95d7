"""One NEAT generation on fixed shapes: species statistics, stagnation and refocus,
offspring allocation (eq 2.13, largest remainder), culling, elitism, linear-ranking
stochastic universal sampling, crossover and mutation.

Everything is vectorised over the population; nothing loops over genomes or genes
in Python. Offspring are laid out in contiguous blocks per species (species slot
order), the elite, if any, first in its block.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.genome import operators as ops
from neatq_jax.genome.innovation import (
    InnovationRecord,
    assign_add_conn,
    assign_add_node,
)
from neatq_jax.genome.layout import Population, take
from neatq_jax.genome.params import NeatParams
from neatq_jax.genome.speciation import GeneSet


class SpeciesState(NamedTuple):
    """Species records in S = s_max slots (a pytree)."""

    alive: jax.Array  # bool [S]
    ident: jax.Array  # int32 [S] global species id (for reporting)
    refs: GeneSet  # [S, C] reference gene sets used by the last speciation
    age: jax.Array  # int32 [S] generations recorded in max_hist
    max_hist: jax.Array  # float32 [S, H] max raw fitness, last column = latest
    next_ident: jax.Array  # int32 scalar


def empty_species(params: NeatParams) -> SpeciesState:
    """No species yet."""
    s, c = params.s_max, params.c_max
    return SpeciesState(
        alive=jnp.zeros(s, jnp.bool_),
        ident=jnp.full(s, -1, jnp.int32),
        refs=GeneSet(
            jnp.zeros((s, c), jnp.int32),
            jnp.zeros((s, c), jnp.float32),
            jnp.zeros((s, c), jnp.bool_),
        ),
        age=jnp.zeros(s, jnp.int32),
        max_hist=jnp.zeros((s, params.history_len), jnp.float32),
        next_ident=jnp.int32(0),
    )


def species_summary(
    fitness: jax.Array, species_of: jax.Array, s_max: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Member count (int32), mean and max raw fitness per species slot, each `[S]`."""
    count = jax.ops.segment_sum(jnp.ones_like(species_of), species_of, s_max)
    total = jax.ops.segment_sum(fitness, species_of, s_max)
    best = jax.ops.segment_max(fitness, species_of, s_max)
    mean = total / jnp.maximum(count, 1).astype(fitness.dtype)
    return count, mean, jnp.where(count > 0, best, 0.0)


def _flat(window: jax.Array, threshold: float) -> jax.Array:
    """Whether every entry of each row stays within threshold of the row mean."""
    return jnp.all(jnp.abs(window - window.mean(-1, keepdims=True)) < threshold, -1)


def stagnation_and_refocus(
    species: SpeciesState, count: jax.Array, mean: jax.Array, best: jax.Array,
    params: NeatParams,
) -> tuple[SpeciesState, jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """Record this generation's max; return (species, share [S], n_stagnant, refocus).

    Stagnation: the last `stagnation_generations` maxima (incl. this one) all lie
    within the threshold of their mean → the species' share becomes
    `stagnant_fitness`. Refocus: the same test over `refocus_generations` for the
    species with the top max → every species ranked below `refocus_species` (among
    those with max > 0) gets `stagnant_fitness`.
    """
    live = count > 0
    hist_len = params.history_len
    n_stag = params.stagnation_generations
    window = jnp.concatenate(
        [species.max_hist[:, hist_len - (n_stag - 1) :], best[:, None]], axis=1
    )
    stagnant = (
        live & (species.age >= n_stag - 1) & _flat(window, params.stagnation_threshold)
    )
    hist = jnp.concatenate([species.max_hist[:, 1:], best[:, None]], axis=1)
    age = jnp.where(live, jnp.minimum(species.age + 1, hist_len), species.age)
    tiny = jnp.float32(params.stagnant_fitness)
    share = jnp.where(stagnant, tiny, mean)

    top_score = jnp.where(live, best, -jnp.inf)
    top = jnp.argmax(top_score)
    n_ref = params.refocus_generations
    refocus = (age[top] >= n_ref) & _flat(
        hist[top, hist_len - n_ref :], params.refocus_threshold
    )
    rank = jnp.argsort(jnp.argsort(-top_score, stable=True), stable=True)
    culled = live & (best > 0) & (rank >= params.refocus_species)
    share = jnp.where(refocus & culled, tiny, share)
    share = jnp.where(live, share, 0.0)
    species = species._replace(max_hist=hist, age=age)
    return species, share, jnp.sum(stagnant, dtype=jnp.int32), refocus


def allocate_offspring(share: jax.Array, count: jax.Array, pop_size: int) -> jax.Array:
    """Offspring per species `[S]` ∝ share (eq 2.13), summing exactly to pop_size.

    Largest-remainder rounding; ties go to the lower slot. If every share is 0 the
    allocation is proportional to species size instead.
    """
    live = count > 0
    total = jnp.sum(share)
    share = jnp.where(total > 0, share, count.astype(share.dtype))
    raw = share / jnp.sum(share) * pop_size
    base = jnp.floor(raw).astype(jnp.int32)
    rest = pop_size - jnp.sum(base)
    frac = jnp.where(live, raw - base.astype(raw.dtype), -1.0)
    order_rank = jnp.argsort(jnp.argsort(-frac, stable=True), stable=True)
    n_live = jnp.maximum(jnp.sum(live, dtype=jnp.int32), 1)
    # rest can exceed the live count only by float rounding: cycle over them.
    extra = rest // n_live + (order_rank < rest % n_live).astype(jnp.int32)
    return jnp.where(live, base + extra, 0).astype(jnp.int32)


def sus_rank(x: jax.Array, n: jax.Array, pressure: float) -> jax.Array:
    """Rank (0 = worst) that linear ranking selects for pointer `x` in [0, 1).

    With n candidates rank r has probability (2-s + 2(s-1)·r/(n-1))/n; the
    cumulative probability of ranks < m is b·m² + (a-b)·m, a = (2-s)/n,
    b = (s-1)/(n(n-1)). Solved in closed form, then corrected by ±1 for rounding.
    """
    nf = jnp.maximum(n, 1).astype(jnp.float32)
    a = (2.0 - pressure) / nf
    b = jnp.where(n > 1, (pressure - 1.0) / (nf * jnp.maximum(nf - 1.0, 1.0)), 0.0)

    def cum(m: jax.Array) -> jax.Array:
        """Cumulative probability of the m worst ranks."""
        m = m.astype(jnp.float32)
        return b * m * m + (a - b) * m

    safe_b = jnp.where(b > 0, b, 1.0)
    disc = jnp.sqrt(jnp.maximum((a - b) ** 2 + 4.0 * b * x, 0.0))
    root = jnp.where(
        b > 0, (disc - (a - b)) / (2.0 * safe_b), x / jnp.maximum(a, 1e-30)
    )
    m = jnp.floor(root).astype(jnp.int32) + 1
    m = jnp.where(cum(m - 1) > x, m - 1, m)
    m = jnp.where(cum(m) <= x, m + 1, m)
    return jnp.clip(m - 1, 0, jnp.maximum(n - 1, 0))


class Selection(NamedTuple):
    """Parents of each offspring slot `[P]` and per-species picks `[S]`."""

    parent1: jax.Array  # int32 [P]
    parent2: jax.Array  # int32 [P]
    crossover: jax.Array  # bool [P]
    elite: jax.Array  # bool [P] exact copy of parent1 (the champion)
    reference: jax.Array  # int32 [S] random member: next speciation reference


def select_parents(
    key: jax.Array, fitness: jax.Array, species_of: jax.Array, count: jax.Array,
    n_off: jax.Array, params: NeatParams,
) -> Selection:  # fmt: skip
    """Culling, elitism and linear-ranking SUS within each species."""
    p, s = params.pop_size, params.s_max
    per_species, per_slot = uniforms(key, (3, s), (4, p))
    u_first, u_second, u_ref = per_species
    u_perm, u_cross, u_inter, u_mate = per_slot
    order = jnp.lexsort((fitness, species_of))  # by species, then fitness ascending
    start = jnp.cumsum(count) - count
    kill = jnp.where(
        count > params.kill_min_size,
        jnp.floor(params.kill_fraction * count.astype(jnp.float32)).astype(jnp.int32),
        0,
    )
    kill = jnp.minimum(kill, jnp.maximum(count - params.keep_min, 0))
    survivors = count - kill
    elite_k = (count >= params.elite_min_size) & (n_off >= 1)

    # Offspring slot j belongs to species sp[j], local index t[j] in its block.
    ends = jnp.cumsum(n_off)
    j = jnp.arange(p, dtype=jnp.int32)
    # sp[j] = number of block ends <= j (a scatter + cumsum instead of a search).
    sp = jnp.cumsum(jnp.zeros(p + 1, jnp.int32).at[ends].add(1))[:p]
    t = j - (ends - n_off)[sp]
    elite = elite_k[sp] & (t == 0)
    n_sel = jnp.maximum(n_off - elite_k.astype(jnp.int32), 1)  # non-elite offspring
    t1 = t - elite_k[sp].astype(jnp.int32)
    # Parent 2 uses its own SUS comb, paired with parent 1 by a random permutation
    # of the block (elite slot sorted first so it keeps local index 0).
    block_key = sp.astype(jnp.float32) + jnp.where(elite, 0.0, 0.5 + 0.4995 * u_perm)
    pos = jnp.zeros(p, jnp.int32).at[jnp.argsort(block_key, stable=True)].set(j)
    t2 = pos - (ends - n_off)[sp] - elite_k[sp].astype(jnp.int32)

    def pick(u: jax.Array, local: jax.Array) -> jax.Array:
        """Population index selected by the SUS pointer of local offspring index."""
        x = (u[sp] + local.astype(jnp.float32)) / n_sel[sp].astype(jnp.float32)
        r = sus_rank(
            jnp.clip(x, 0.0, 1.0 - 1e-7), survivors[sp], params.selection_pressure
        )
        return order[start[sp] + kill[sp] + r]

    parent1 = pick(u_first, t1)
    parent2 = pick(u_second, t2)
    mate = jnp.minimum(jnp.floor(u_mate * p).astype(jnp.int32), p - 1)
    parent2 = jnp.where(u_inter < params.p_interspecies, mate, parent2)
    champion = order[jnp.maximum(start + count - 1, 0)]
    parent1 = jnp.where(elite, champion[sp], parent1).astype(jnp.int32)
    cross = ~elite & (survivors[sp] > 1) & (u_cross < params.p_crossover)
    member = jnp.floor(u_ref * count.astype(jnp.float32)).astype(jnp.int32)
    reference = order[start + jnp.clip(member, 0, jnp.maximum(count - 1, 0))]
    return Selection(parent1, parent2.astype(jnp.int32), cross, elite, reference)


class OffspringStats(NamedTuple):
    """Structural-mutation counters of one generation (int32 scalars)."""

    added_nodes: jax.Array
    added_conns: jax.Array
    skipped_node_full: jax.Array
    skipped_conn_full: jax.Array


def make_offspring(
    key: jax.Array, pop: Population, fitness: jax.Array, sel: Selection,
    record: InnovationRecord, params: NeatParams,
) -> tuple[Population, InnovationRecord, OffspringStats]:  # fmt: skip
    """Build the next population `[P]` from the selection (crossover + mutation)."""
    p, c, n = params.pop_size, params.c_max, params.n_max
    u_gene, u_node, u_scalar = uniforms(key, (5, p, c), (2, p, n), (5, p))
    u_cross, u_reen, u_wmask, u_wdelta, u_split = u_gene
    u_mode, u_node_do, u_conn_do, u_rec, u_new_w = u_scalar

    second_fitter = sel.crossover & (fitness[sel.parent2] > fitness[sel.parent1])
    fitter = jnp.where(second_fitter, sel.parent2, sel.parent1)
    other = jnp.where(second_fitter, sel.parent1, sel.parent2)
    child = take(pop, fitter)
    crossed = jax.vmap(ops.crossover)(
        u_cross, child, pop.conn_innov[other], pop.conn_weight[other],
        pop.conn_enabled[other], pop.conn_used[other], u_mode < params.p_multipoint,
    )  # fmt: skip
    child = _where_genome(sel.crossover, crossed, child)

    mutate = ~sel.elite
    mutated = jax.vmap(ops.reenable, in_axes=(0, 0, None))(
        u_reen, child, params.p_reenable
    )
    mutated = jax.vmap(ops.mutate_weights, in_axes=(0, 0, 0, None))(
        u_wmask, u_wdelta, mutated, params
    )
    child = _where_genome(mutate, mutated, child)

    node_prop = jax.vmap(ops.propose_add_node, in_axes=(0, 0, 0, None))(
        u_node_do, u_split, child, params
    )
    node_prop = _mask_proposal(node_prop, mutate)
    split_innov = jnp.take_along_axis(child.conn_innov, node_prop.src[:, None], 1)[:, 0]
    record, node_id, innov_in = assign_add_node(record, split_innov, node_prop.valid)
    child = jax.vmap(ops.apply_add_node)(child, node_prop, node_id, innov_in)

    conn_prop = jax.vmap(ops.propose_add_conn, in_axes=(0, 1, 0, None))(
        jnp.stack([u_conn_do, u_rec], axis=1), u_node, child, params
    )
    conn_prop = _mask_proposal(conn_prop, mutate)
    from_id = jnp.take_along_axis(child.node_id, conn_prop.src[:, None], 1)[:, 0]
    to_id = jnp.take_along_axis(child.node_id, conn_prop.dst[:, None], 1)[:, 0]
    record, innov = assign_add_conn(record, from_id, to_id, conn_prop.valid)
    child = jax.vmap(ops.apply_add_conn, in_axes=(0, 0, 0, 0, None))(
        u_new_w, child, conn_prop, innov, params
    )
    stats = OffspringStats(
        added_nodes=jnp.sum(node_prop.valid, dtype=jnp.int32),
        added_conns=jnp.sum(conn_prop.valid, dtype=jnp.int32),
        skipped_node_full=jnp.sum(node_prop.full, dtype=jnp.int32),
        skipped_conn_full=jnp.sum(conn_prop.full, dtype=jnp.int32),
    )
    return child, record, stats


def uniforms(key: jax.Array, *shapes: tuple[int, ...]) -> list[jax.Array]:
    """U[0, 1) float32 arrays of the given shapes from ONE random draw.

    Each `jax.random` call inlines a threefry kernel whose compile time dominates
    `tell`'s, so all of a step's randomness is drawn at once and sliced.
    """
    sizes = [int(np.prod(sh)) for sh in shapes]
    flat = jax.random.uniform(key, (sum(sizes),))
    parts = jnp.split(flat, np.cumsum(sizes)[:-1])
    return [x.reshape(sh) for x, sh in zip(parts, shapes, strict=True)]


def _where_genome(mask: jax.Array, a: Population, b: Population) -> Population:
    """Per-genome select: `a` where mask `[P]` else `b`."""

    def sel(x: jax.Array, y: jax.Array) -> jax.Array:
        """Broadcast the genome mask over trailing axes."""
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree.map(sel, a, b)


def _mask_proposal(prop: ops.Proposal, mask: jax.Array) -> ops.Proposal:
    """Drop proposals of genomes that must not mutate (elites)."""
    return prop._replace(valid=prop.valid & mask, full=prop.full & mask)

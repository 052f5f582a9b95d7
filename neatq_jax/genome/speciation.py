"""Compatibility distance (eq 2.14) and first-match speciation on fixed species slots.

Species live in S = s_max slots. Each live slot has a reference gene set (innovation,
weight, used `[S, C]`), a random member of that species in the previous generation.
A genome joins the oldest live species (lowest global id) whose reference is within
the threshold; otherwise it founds a new species in the first free slot and becomes
its reference, and later genomes are tested against it too: exactly the listing's
sequential loop, where species are numbered in order of creation. If all slots are
taken, the genome joins the closest species and is counted as an overflow.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from neatq_jax.genome.layout import INNOV_UNUSED
from neatq_jax.genome.operators import align
from neatq_jax.genome.params import NeatParams

FOUNDER_BATCH = 8  # would-be founders whose distances are computed together


class GeneSet(NamedTuple):
    """The connection-gene fields the distance needs (`[..., C]` each)."""

    innov: jax.Array
    weight: jax.Array
    used: jax.Array


def distance(a: GeneSet, b: GeneSet, c1: float, c2: float, c3: float) -> jax.Array:
    """δ = c1·E/N + c2·D/N + c3·W̄ of two single gene sets (eq 2.14), float32 scalar.

    E: excess genes (innovation above the other genome's largest), D: disjoint
    genes, W̄: mean |weight difference| of matching genes (0 if none), N: gene count
    of the larger genome (enabled and disabled genes all count).
    """
    idx, match = align(a.innov, a.used, b.innov, b.used)
    n_match = jnp.sum(match, dtype=jnp.int32)
    n_a = jnp.sum(a.used, dtype=jnp.int32)
    n_b = jnp.sum(b.used, dtype=jnp.int32)
    max_a = jnp.max(jnp.where(a.used, a.innov, -1))
    max_b = jnp.max(jnp.where(b.used, b.innov, -1))
    excess = jnp.sum(a.used & (a.innov > max_b), dtype=jnp.int32) + jnp.sum(
        b.used & (b.innov > max_a), dtype=jnp.int32
    )
    disjoint = n_a + n_b - 2 * n_match - excess
    diff = jnp.where(match, jnp.abs(a.weight - b.weight[idx]), 0.0)
    w_bar = jnp.sum(diff) / jnp.maximum(n_match, 1).astype(diff.dtype)
    return _delta(excess, disjoint, w_bar, jnp.maximum(n_a, n_b), c1, c2, c3)


def _delta(
    excess: jax.Array, disjoint: jax.Array, w_bar: jax.Array, n_genes: jax.Array,
    c1: float, c2: float, c3: float,
) -> jax.Array:  # fmt: skip
    """c1·E/N + c2·D/N + c3·W̄ with N = max(n_genes, 1)."""
    n = jnp.maximum(n_genes, 1).astype(w_bar.dtype)
    return (
        c1 * excess.astype(w_bar.dtype) / n
        + c2 * disjoint.astype(w_bar.dtype) / n
        + c3 * w_bar
    )


def distance_matrix(
    genes: GeneSet, refs: GeneSet, params: NeatParams, prefix: int = 0
) -> jax.Array:
    """Distances `[P, S]` of genomes `[P, C]` to references `[S, C]` (eq 2.14).

    Same value as `distance` for every pair, computed without a per-pair search:
    the references' genes go into one sorted table with a presence mask and weight
    per reference, and each genome gene is looked up once. `prefix` is the number
    of leading slots known to hold the same innovations in every genome and
    reference (the initial genes, see `layout`); they are compared positionally.
    """
    n_ref, c = refs.innov.shape
    t = c - prefix
    r_innov = jnp.where(refs.used, refs.innov, INNOV_UNUSED)[:, prefix:]
    order = jnp.argsort(r_innov.reshape(-1))
    table = r_innov.reshape(-1)[order]  # [S*T] sorted innovations
    owner = (order // t).astype(jnp.int32)
    first = jnp.concatenate([jnp.ones(1, jnp.bool_), table[1:] != table[:-1]])
    row = jnp.cumsum(first, dtype=jnp.int32) - 1  # distinct-innovation row
    present = (
        jnp.zeros((n_ref * t, n_ref), jnp.bool_)
        .at[row, owner]
        .set(table != INNOV_UNUSED)
    )
    r_weight = refs.weight[:, prefix:].reshape(-1)[order]
    weights = jnp.zeros((n_ref * t, n_ref), r_weight.dtype).at[row, owner].set(r_weight)

    g_innov, g_used = genes.innov[:, prefix:], genes.used[:, prefix:]
    g_weight = genes.weight[:, prefix:]
    pos = jnp.minimum(jnp.searchsorted(table, g_innov), n_ref * t - 1)
    found = g_used & (table[pos] == g_innov)
    r = row[pos]
    match = found[..., None] & present[r]  # [P, T, S]
    diff = jnp.abs(g_weight[..., None] - weights[r])
    w_sum = jnp.sum(jnp.where(match, diff, 0.0), axis=1)
    n_match = jnp.sum(match, axis=1, dtype=jnp.int32)
    if prefix:
        head = jnp.abs(genes.weight[:, None, :prefix] - refs.weight[None, :, :prefix])
        w_sum = w_sum + jnp.sum(head, axis=-1)
        n_match = n_match + prefix

    n_a = jnp.sum(genes.used, axis=1, dtype=jnp.int32)[:, None]
    n_b = jnp.sum(refs.used, axis=1, dtype=jnp.int32)[None, :]
    max_a = jnp.max(jnp.where(genes.used, genes.innov, -1), axis=1)
    max_b = jnp.max(jnp.where(refs.used, refs.innov, -1), axis=1)
    excess_a = jnp.sum(
        g_used[..., None] & (g_innov[..., None] > max_b[None, None, :]),
        axis=1,
        dtype=jnp.int32,
    )
    rt_innov, rt_used = refs.innov[:, prefix:], refs.used[:, prefix:]
    excess_b = jnp.sum(
        rt_used[..., None] & (rt_innov[..., None] > max_a[None, None, :]),
        axis=1,
        dtype=jnp.int32,
    ).T
    excess = excess_a + excess_b
    disjoint = n_a + n_b - 2 * n_match - excess
    w_bar = w_sum / jnp.maximum(n_match, 1).astype(w_sum.dtype)
    n_genes = jnp.maximum(n_a, n_b)
    return _delta(excess, disjoint, w_bar, n_genes, params.c1, params.c2, params.c3)


class Speciation(NamedTuple):
    """Result of `speciate`."""

    species_of: jax.Array  # int32 [P] species slot of each genome
    refs: GeneSet  # [S, C] references incl. founders of new species
    alive: jax.Array  # bool [S] slots with a reference (may still have 0 members)
    founded: jax.Array  # bool [S] slots founded in this call
    overflow: jax.Array  # int32: genomes forced into the closest species


def speciate(
    genes: GeneSet,
    refs: GeneSet,
    alive: jax.Array,
    age_order: jax.Array,
    threshold: jax.Array,
    params: NeatParams,
) -> Speciation:
    """Assign genomes `[P, C]` to species slots; found new species as needed.

    `age_order [S]` ranks the live species by age (e.g. their global ids; lower is
    older); founders are newer than all of them, in order of foundation.
    """
    prefix = params.n_initial_connections
    d = distance_matrix(genes, refs, params, prefix)
    hit = alive[None, :] & (d < threshold)
    assigned = jnp.any(hit, axis=1)
    big = jnp.iinfo(jnp.int32).max
    oldest = jnp.argmin(jnp.where(hit, age_order[None, :], big), axis=1)
    species_of = oldest.astype(jnp.int32)
    p = species_of.shape[0]

    batch = min(FOUNDER_BATCH, params.s_max)

    def cond(carry: tuple) -> jax.Array:
        """Some genome is unassigned and a slot is free."""
        _, assigned, _, alive, _ = carry
        return jnp.any(~assigned) & jnp.any(~alive)

    def body(carry: tuple) -> tuple:
        """Resolve the next `batch` unassigned genomes as would-be founders.

        Their distances to everyone come from one batched call; then, in index
        order, each candidate still unassigned founds a species in the first free
        slot and absorbs the unassigned genomes within the threshold — the same
        outcome as founding one at a time.
        """
        unassigned = ~carry[1]
        cand = jnp.nonzero(unassigned, size=batch, fill_value=0)[0]
        n_cand = jnp.minimum(jnp.sum(unassigned, dtype=jnp.int32), batch)
        cand_genes = jax.tree.map(lambda x: x[cand], genes)
        d_cand = distance_matrix(genes, cand_genes, params, prefix)  # [P, batch]

        def found(k: jax.Array, carry: tuple) -> tuple:
            """Candidate k founds a species if still unassigned and a slot is free."""
            species_of, assigned, refs, alive, d = carry
            i = cand[k]
            ok = (k < n_cand) & ~assigned[i] & jnp.any(~alive)
            slot = jnp.argmax(~alive).astype(jnp.int32)
            joins = ok & ~assigned & ((d_cand[:, k] < threshold) | (jnp.arange(p) == i))
            refs = jax.tree.map(
                lambda r, x: r.at[slot].set(jnp.where(ok, x[k], r[slot])),
                refs,
                cand_genes,
            )
            return (
                jnp.where(joins, slot, species_of),
                assigned | joins,
                refs,
                alive.at[slot].set(alive[slot] | ok),
                d.at[:, slot].set(jnp.where(ok, d_cand[:, k], d[:, slot])),
            )

        return lax.fori_loop(0, batch, found, carry)

    species_of, assigned, refs, alive_out, d = lax.while_loop(
        cond, body, (species_of, assigned, refs, alive, d)
    )
    closest = jnp.argmin(jnp.where(alive_out[None, :], d, jnp.inf), axis=1)
    species_of = jnp.where(assigned, species_of, closest.astype(jnp.int32))
    return Speciation(
        species_of=species_of,
        refs=refs,
        alive=alive_out,
        founded=alive_out & ~alive,
        overflow=jnp.sum(~assigned, dtype=jnp.int32),
    )

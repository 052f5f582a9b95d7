"""Per-genome NEAT operators: alignment, crossover, weight mutation, re-enable, and
the two structural mutations (split into propose → population-wide innovation
assignment → apply, so identical mutations can be merged; see `innovation.py`).

All functions act on ONE genome (`Genome` fields without the P axis) and are
vmapped by `reproduction.py`. Randomness comes in as uniform [0, 1) draws (`u...`)
that the caller generates for the whole population at once (`reproduction.uniforms`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from neatq_jax.genome.layout import (
    KIND_HIDDEN,
    KIND_OUTPUT,
    Genome,
    num_genes,
)
from neatq_jax.genome.params import NeatParams


def align(
    innov_a: jax.Array, used_a: jax.Array, innov_b: jax.Array, used_b: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """For each gene of A `[C]`: its slot in B and whether B has that innovation.

    Relies on the layout invariant that genes are sorted by innovation.
    """
    c = innov_b.shape[-1]
    idx = jnp.minimum(jnp.searchsorted(innov_b, innov_a), c - 1).astype(jnp.int32)
    match = used_a & used_b[idx] & (innov_b[idx] == innov_a)
    return idx, match


def crossover(
    u_gene: jax.Array,
    fitter: Genome,
    other_innov: jax.Array,
    other_weight: jax.Array,
    other_enabled: jax.Array,
    other_used: jax.Array,
    multipoint: jax.Array,
) -> Genome:
    """Child of `fitter` and `other`, aligned by innovation.

    The child has the fitter parent's genes and nodes (so disjoint and excess genes
    come from the fitter parent). For matching genes, in multipoint mode the weight
    and enabled flag come from a random parent per gene; otherwise the weight is the
    mean of both parents and the enabled flag comes from a random parent.
    `u_gene [C]` picks the parent of each gene.
    """
    idx, match = align(fitter.conn_innov, fitter.conn_used, other_innov, other_used)
    pick_other = match & (u_gene < 0.5)
    w_other = other_weight[idx]
    mean = 0.5 * (fitter.conn_weight + w_other)
    weight = jnp.where(
        multipoint,
        jnp.where(pick_other, w_other, fitter.conn_weight),
        jnp.where(match, mean, fitter.conn_weight),
    )
    enabled = jnp.where(pick_other, other_enabled[idx], fitter.conn_enabled)
    return fitter._replace(conn_weight=weight, conn_enabled=enabled)


def reenable(u_gene: jax.Array, genome: Genome, p_reenable: float) -> Genome:
    """Re-enable each disabled gene with probability `p_reenable` (`u_gene [C]`)."""
    flip = u_gene < p_reenable
    return genome._replace(conn_enabled=genome.conn_enabled | (genome.conn_used & flip))


def mutate_weights(
    u_mask: jax.Array, u_delta: jax.Array, genome: Genome, params: NeatParams
) -> Genome:
    """Perturb each gene with prob. p_mutate_weight by U(±range/2), then cap at ±cap.

    `u_mask [C]` decides which genes move, `u_delta [C]` by how much.
    """
    mask = genome.conn_used & (u_mask < params.p_mutate_weight)
    delta = uniform_weight(u_delta, params).astype(genome.conn_weight.dtype)
    weight = genome.conn_weight + jnp.where(mask, delta, jnp.zeros_like(delta))
    weight = jnp.clip(weight, -params.weight_cap, params.weight_cap)
    return genome._replace(conn_weight=jnp.where(genome.conn_used, weight, 0.0))


def uniform_weight(u: jax.Array, params: NeatParams) -> jax.Array:
    """Map U[0, 1) draws to weights U[-range/2, range/2)."""
    return (u - 0.5) * params.weight_range


def _random_choice(u: jax.Array, candidates: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Uniform random index among True entries of `candidates` (`u` same shape)."""
    scores = jnp.where(candidates, u, -1.0)
    return jnp.argmax(scores).astype(jnp.int32), jnp.any(candidates)


class Proposal(NamedTuple):
    """A structural mutation one genome wants; `valid` False → nothing happens."""

    valid: jax.Array  # bool: mutation goes ahead
    full: jax.Array  # bool: wanted but skipped for lack of a free slot
    src: jax.Array  # int32 slot: add-node: split gene slot; add-conn: from slot
    dst: jax.Array  # int32 slot: add-conn "to" slot (unused for add-node)


def propose_add_node(
    u_do: jax.Array, u_gene: jax.Array, genome: Genome, params: NeatParams
) -> Proposal:
    """Pick an enabled gene to split, if the genome has room for 1 node and 2 genes.

    `u_do` (scalar) decides whether to mutate, `u_gene [C]` which gene to split.
    """
    want = u_do < params.p_add_node
    n_nodes = jnp.sum(genome.node_active, dtype=jnp.int32)
    room = (n_nodes < params.n_max) & (num_genes(genome) + 2 <= params.c_max)
    slot, any_enabled = _random_choice(u_gene, genome.conn_used & genome.conn_enabled)
    return Proposal(want & room & any_enabled, want & ~room, slot, jnp.int32(0))


def apply_add_node(
    genome: Genome, proposal: Proposal, node_id: jax.Array, innov_in: jax.Array
) -> Genome:
    """Split gene `proposal.src`: disable it, add node, in-weight 1, out-weight old."""
    ok = proposal.valid
    c = genome.conn_innov.shape[-1]
    n = genome.node_kind.shape[-1]
    split = proposal.src
    node_slot = jnp.where(ok, jnp.sum(genome.node_active, dtype=jnp.int32), n)
    g = jnp.where(ok, num_genes(genome), c)  # out-of-range index → update dropped
    gi = jnp.stack([g, g + 1])
    new_slot = jnp.minimum(node_slot, n - 1)  # only read when ok

    def put(a: jax.Array, values: jax.Array) -> jax.Array:
        """Write the two new genes (no-op when not ok)."""
        return a.at[gi].set(values.astype(a.dtype), mode="drop")

    return genome._replace(
        node_id=genome.node_id.at[node_slot].set(node_id, mode="drop"),
        node_kind=genome.node_kind.at[node_slot].set(KIND_HIDDEN, mode="drop"),
        node_active=genome.node_active.at[node_slot].set(True, mode="drop"),
        conn_innov=put(genome.conn_innov, jnp.stack([innov_in, innov_in + 1])),
        conn_src=put(genome.conn_src, jnp.stack([genome.conn_src[split], new_slot])),
        conn_dst=put(genome.conn_dst, jnp.stack([new_slot, genome.conn_dst[split]])),
        conn_weight=put(
            genome.conn_weight,
            jnp.stack(
                [jnp.ones_like(genome.conn_weight[split]), genome.conn_weight[split]]
            ),
        ),
        conn_enabled=put(genome.conn_enabled, jnp.array([True, True]))
        .at[split]
        .set(genome.conn_enabled[split] & ~ok),
        conn_used=put(genome.conn_used, jnp.array([True, True])),
    )


def descendants(genome: Genome, start: jax.Array) -> jax.Array:
    """Nodes reachable from slot `start` via enabled genes, incl. start (bool `[N]`)."""
    n = genome.node_kind.shape[-1]
    live = (genome.conn_used & genome.conn_enabled).astype(jnp.float32)
    adj = jnp.zeros((n, n), jnp.float32).at[genome.conn_src, genome.conn_dst].max(live)
    r0 = jnp.arange(n) == start

    def body(carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        """One breadth-first expansion."""
        r, _ = carry
        r_new = r | ((r.astype(jnp.float32) @ adj) > 0)
        return r_new, jnp.any(r_new != r)

    return lax.while_loop(lambda c: c[1], body, (r0, jnp.bool_(True)))[0]


def propose_add_conn(
    u_do: jax.Array, u_node: jax.Array, genome: Genome, params: NeatParams
) -> Proposal:
    """Pick a new (from, to) pair; recurrent pairs only with prob. p_recurrency.

    The "to" node is drawn uniformly among hidden/output nodes that still lack an
    incoming link from some node; the "from" node among all nodes not yet linked to
    it. A pair is recurrent when "from" is reachable from "to" (self-loops
    included); when recurrency is not allowed this time and only recurrent pairs are
    left for that "to" node, no connection is added (as the listing notes).
    `u_do [2]`: mutate?, recurrency allowed?; `u_node [2, N]`: "to" and "from" picks.
    """
    n = genome.node_kind.shape[-1]
    want = u_do[0] < params.p_add_conn
    room = num_genes(genome) < params.c_max
    exists = (
        jnp.zeros((n, n), jnp.bool_)
        .at[genome.conn_src, genome.conn_dst]
        .max(genome.conn_used)
    )
    free = genome.node_active[:, None] & ~exists  # free[i, j]: i → j could be added
    is_target = genome.node_active & (
        (genome.node_kind == KIND_OUTPUT) | (genome.node_kind == KIND_HIDDEN)
    )
    dst, any_target = _random_choice(u_node[0], is_target & jnp.any(free, axis=0))
    recurrent = descendants(genome, dst)
    allow_rec = u_do[1] < params.p_recurrency
    src, any_src = _random_choice(u_node[1], free[:, dst] & (allow_rec | ~recurrent))
    return Proposal(want & room & any_target & any_src, want & ~room, src, dst)


def apply_add_conn(
    u_weight: jax.Array, genome: Genome, proposal: Proposal, innov: jax.Array,
    params: NeatParams,
) -> Genome:  # fmt: skip
    """Append gene `src → dst` with weight U(±range/2) (from `u_weight`) if valid."""
    g = jnp.where(proposal.valid, num_genes(genome), genome.conn_innov.shape[-1])
    weight = uniform_weight(u_weight, params)

    def put(a: jax.Array, value: jax.Array | bool) -> jax.Array:
        """Write the new gene (no-op when not valid)."""
        return a.at[g].set(jnp.asarray(value).astype(a.dtype), mode="drop")

    return genome._replace(
        conn_innov=put(genome.conn_innov, innov),
        conn_src=put(genome.conn_src, proposal.src),
        conn_dst=put(genome.conn_dst, proposal.dst),
        conn_weight=put(genome.conn_weight, weight),
        conn_enabled=put(genome.conn_enabled, True),
        conn_used=put(genome.conn_used, True),
    )

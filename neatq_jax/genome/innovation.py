"""Innovation record: global innovation and node-id counters (a checkpointable pytree).

All structural mutations of one generation happen inside one jitted `tell`, so
identical mutations are merged there by sorting the proposals of the whole
population: the same split connection (add-node) or the same (from id, to id) pair
(add-connection) gets the same innovation number(s) and node id. Only the counters
have to persist between generations.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class InnovationRecord(NamedTuple):
    """Next free innovation number and node id (int32 scalars)."""

    next_innovation: jax.Array
    next_node_id: jax.Array


def init_record(n_initial_connections: int, n_fixed_nodes: int) -> InnovationRecord:
    """Record after the initial population (innovations 0..K0-1, nodes 0..n_fixed-1)."""
    return InnovationRecord(jnp.int32(n_initial_connections), jnp.int32(n_fixed_nodes))


def unique_rank(keys: tuple[jax.Array, ...], valid: jax.Array) -> tuple[jax.Array, ...]:
    """Rank `[P]` of each valid key tuple among the distinct valid tuples, and count.

    Equal tuples share a rank; ranks follow the sorted order of the keys, so they do
    not depend on where in the population a mutation happened. Invalid entries get
    an unspecified rank.
    """
    order = jnp.lexsort((*keys, ~valid))  # valid first, then by key
    sorted_keys = [k[order] for k in keys]
    sorted_valid = valid[order]
    differs = jnp.zeros_like(sorted_valid)
    for k in sorted_keys:
        differs = differs | (k != jnp.roll(k, 1))
    first = sorted_valid & differs.at[0].set(True)
    rank_sorted = jnp.cumsum(first, dtype=jnp.int32) - 1
    rank = jnp.zeros_like(rank_sorted).at[order].set(rank_sorted)
    return rank, jnp.sum(first, dtype=jnp.int32)


def assign_add_node(
    record: InnovationRecord, split_innov: jax.Array, valid: jax.Array
) -> tuple[InnovationRecord, jax.Array, jax.Array]:
    """Node id `[P]` and in-link innovation `[P]` (out-link is +1) for each split.

    `split_innov [P]` is the innovation of the connection each genome splits,
    `valid [P]` marks genomes that really add a node.
    """
    rank, n_new = unique_rank((split_innov,), valid)
    node_id = record.next_node_id + rank
    innov_in = record.next_innovation + 2 * rank
    record = InnovationRecord(
        record.next_innovation + 2 * n_new, record.next_node_id + n_new
    )
    return record, node_id, innov_in


def assign_add_conn(
    record: InnovationRecord, from_id: jax.Array, to_id: jax.Array, valid: jax.Array
) -> tuple[InnovationRecord, jax.Array]:
    """Innovation `[P]` for each new connection, keyed by global (from id, to id)."""
    rank, n_new = unique_rank((from_id, to_id), valid)
    innov = record.next_innovation + rank
    return record._replace(next_innovation=record.next_innovation + n_new), innov

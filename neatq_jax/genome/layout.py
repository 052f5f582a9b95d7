"""Padded genome layout: a population is a NamedTuple of stacked fixed-size arrays.

Shapes (P = pop_size, N = n_max node slots, C = c_max connection slots)::

    node_id       int32  [P, N]  global node id (id == slot for the fixed nodes)
    node_kind     int32  [P, N]  0 unused, 1 input, 2 output, 3 hidden, 4 bias
    node_active   bool   [P, N]  slot holds a node
    conn_innov    int32  [P, C]  innovation number (INNOV_UNUSED in unused slots)
    conn_src      int32  [P, C]  "from" node SLOT index in the same genome
    conn_dst      int32  [P, C]  "to" node SLOT index in the same genome
    conn_weight   float32[P, C]
    conn_enabled  bool   [P, C]
    conn_used     bool   [P, C]  slot holds a connection gene

A single genome is the same NamedTuple without the leading P axis, so every
per-genome function is vmapped over a population.

Node slots are fixed: 0..n_in-1 inputs, n_in bias, n_in+1..n_in+n_out outputs,
hidden nodes after that in order of creation. Active node slots and used connection
slots are always prefixes. Connection genes are sorted by innovation (new genes get
the largest innovation numbers and are appended), and every genome keeps the initial
genes 0..(n_in+1)·n_out-1 in its first slots because genes are never deleted.
`conn_src`/`conn_dst` are slots, directly usable as indices into a node-state vector;
the global node id of an endpoint is `node_id[conn_src]`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.genome.params import NeatParams

KIND_UNUSED = 0
KIND_INPUT = 1
KIND_OUTPUT = 2
KIND_HIDDEN = 3
KIND_BIAS = 4
INNOV_UNUSED = np.iinfo(np.int32).max  # sorts after every real innovation


class Population(NamedTuple):
    """Stacked padded genomes; see the module docstring for shapes and layout."""

    node_id: jax.Array
    node_kind: jax.Array
    node_active: jax.Array
    conn_innov: jax.Array
    conn_src: jax.Array
    conn_dst: jax.Array
    conn_weight: jax.Array
    conn_enabled: jax.Array
    conn_used: jax.Array


Genome = Population  # one genome: the same fields without the leading P axis


def fixed_nodes(params: NeatParams) -> tuple[np.ndarray, np.ndarray]:
    """Node ids and kinds `[N]` of the fixed slots (hidden slots unused)."""
    kind = np.zeros(params.n_max, np.int32)
    kind[: params.n_inputs] = KIND_INPUT
    kind[params.n_inputs] = KIND_BIAS
    kind[params.n_inputs + 1 : params.n_fixed] = KIND_OUTPUT
    node_id = np.where(kind > 0, np.arange(params.n_max), 0).astype(np.int32)
    return node_id, kind


def output_slots(params: NeatParams) -> slice:
    """Slice of the output node slots."""
    return slice(params.n_inputs + 1, params.n_fixed)


def init_population(key: jax.Array, params: NeatParams) -> Population:
    """Initial population: inputs+bias fully connected to outputs, weights uniform in
    ±init_weight_range (SPEC §3: Mayr's ``initial_population``).

    Gene k connects source slot k // n_out (inputs then bias) to output k % n_out and
    has innovation k. Returns a `Population` with leading axis P = pop_size.
    """
    p, c, k0 = params.pop_size, params.c_max, params.n_initial_connections
    node_id, kind = fixed_nodes(params)
    src = np.zeros(c, np.int32)
    dst = np.zeros(c, np.int32)
    src[:k0] = np.arange(k0) // params.n_outputs
    dst[:k0] = params.n_inputs + 1 + np.arange(k0) % params.n_outputs
    innov = np.full(c, INNOV_UNUSED, np.int32)
    innov[:k0] = np.arange(k0)
    used = np.arange(c) < k0
    half = params.init_weight_range
    weight = jax.random.uniform(key, (p, k0), jnp.float32, -half, half)
    weight = jnp.pad(weight, ((0, 0), (0, c - k0)))

    def tile(a: np.ndarray) -> jax.Array:
        """Broadcast one genome's array to the population."""
        return jnp.broadcast_to(jnp.asarray(a), (p, *a.shape))

    return Population(
        node_id=tile(node_id),
        node_kind=tile(kind),
        node_active=tile(kind > 0),
        conn_innov=tile(innov),
        conn_src=tile(src),
        conn_dst=tile(dst),
        conn_weight=weight,
        conn_enabled=tile(used),
        conn_used=tile(used),
    )


def num_hidden(genome: Genome) -> jax.Array:
    """Hidden node count `[...]` (works on a genome or a population)."""
    return jnp.sum(genome.node_kind == KIND_HIDDEN, axis=-1, dtype=jnp.int32)


def num_enabled(genome: Genome) -> jax.Array:
    """Enabled connection count `[...]` (works on a genome or a population)."""
    return jnp.sum(genome.conn_enabled & genome.conn_used, axis=-1, dtype=jnp.int32)


def num_genes(genome: Genome) -> jax.Array:
    """Connection gene count incl. disabled `[...]`."""
    return jnp.sum(genome.conn_used, axis=-1, dtype=jnp.int32)


def take(pop: Population, index: jax.Array | int) -> Population:
    """Gather genomes `pop[index]` (index scalar → one genome, `[K]` → K genomes)."""
    return jax.tree.map(lambda x: x[index], pop)


def make_genome(
    params: NeatParams,
    hidden_ids: Sequence[int],
    genes: Sequence[tuple[int, int, int, float, bool]],
) -> Genome:
    """Build one genome by hand (host side), e.g. for tests and examples.

    `hidden_ids` are the global ids of the hidden nodes (slots n_fixed, ...);
    `genes` are (innovation, from id, to id, weight, enabled) in any order.
    """
    node_id, kind = fixed_nodes(params)
    if params.n_fixed + len(hidden_ids) > params.n_max or len(genes) > params.c_max:
        raise ValueError("genome does not fit n_max / c_max")
    hidden_slots = np.arange(len(hidden_ids)) + params.n_fixed
    node_id[hidden_slots] = hidden_ids
    kind[hidden_slots] = KIND_HIDDEN
    slot_of = {int(i): s for s, i in enumerate(node_id) if kind[s] > 0}
    c = params.c_max
    innov = np.full(c, INNOV_UNUSED, np.int32)
    src, dst = np.zeros(c, np.int32), np.zeros(c, np.int32)
    weight, enabled = np.zeros(c, np.float32), np.zeros(c, bool)
    for g, (i, a, b, w, e) in enumerate(sorted(genes)):
        innov[g], weight[g], enabled[g] = i, w, e
        src[g], dst[g] = slot_of[a], slot_of[b]
    return Population(
        node_id=jnp.asarray(node_id),
        node_kind=jnp.asarray(kind),
        node_active=jnp.asarray(kind > 0),
        conn_innov=jnp.asarray(innov),
        conn_src=jnp.asarray(src),
        conn_dst=jnp.asarray(dst),
        conn_weight=jnp.asarray(weight),
        conn_enabled=jnp.asarray(enabled),
        conn_used=jnp.asarray(np.arange(c) < len(genes)),
    )


def stack(genomes: Sequence[Genome]) -> Population:
    """Stack single genomes into a population `[len(genomes), ...]`."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *genomes)

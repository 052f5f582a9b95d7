"""Relaxation forward pass of a padded genome (SPEC §3, walker listing).

The network of one genome is a dense matrix `W [N, N]` with `W[from_slot, to_slot]`
holding the weight of an enabled connection (0 elsewhere). The state `y [N]` starts
with the inputs in slots 0..n_in-1, 1 in the bias slot, 0.5 in hidden and output
slots (0 in unused slots) and is iterated as `y_j <- sigmoid(sum_i y_i W_ij)` for
hidden and output nodes until every node changes by less than 1e-3, or at most
3 × (connection genes of the genome) times. Recurrent links and self-loops are just
entries of W. Everything here works on one genome; vmap it over a population.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from neatq_jax.genome.layout import (
    KIND_BIAS,
    KIND_HIDDEN,
    KIND_OUTPUT,
    Genome,
    num_genes,
    output_slots,
)
from neatq_jax.genome.params import NeatParams


def dense_weights(genome: Genome) -> jax.Array:
    """Dense weights `W [N, N]`, `W[from_slot, to_slot]`, enabled used genes only."""
    n = genome.node_kind.shape[-1]
    live = genome.conn_enabled & genome.conn_used
    w = jnp.where(live, genome.conn_weight, jnp.zeros_like(genome.conn_weight))
    # .add, not .set: unused slots all point at (0, 0) and must not clobber it.
    return jnp.zeros((n, n), w.dtype).at[genome.conn_src, genome.conn_dst].add(w)


def write_back_weights(genome: Genome, w: jax.Array,
                       cap: float | jax.Array | None = None) -> Genome:
    """Copy `W[from, to]` into enabled genes' weights; disabled genes keep theirs.

    With ``cap`` the copied weights are clipped to ±cap, as mutation clips
    (``NeatParams.weight_cap``): Lamarckian inheritance passes it.
    """
    live = genome.conn_enabled & genome.conn_used
    learned = w[genome.conn_src, genome.conn_dst].astype(genome.conn_weight.dtype)
    if cap is not None:
        cap = jnp.asarray(cap, learned.dtype)
        learned = jnp.clip(learned, -cap, cap)
    return genome._replace(conn_weight=jnp.where(live, learned, genome.conn_weight))


def max_iterations(genome: Genome, iters_per_connection: int = 3) -> jax.Array:
    """Relaxation iteration cap `iters_per_connection × genes` (int32 `[...]`)."""
    return jnp.int32(iters_per_connection) * num_genes(genome)


def relax(
    w: jax.Array,
    node_kind: jax.Array,
    inputs: jax.Array,
    max_iters: jax.Array | int,
    no_change_threshold: float = 1e-3,
) -> tuple[jax.Array, jax.Array]:
    """Relax the network; returns node outputs `y [N]` and the iterations run (int32).

    `w [N, N]`, `node_kind [N]`, `inputs [n_in]` fill slots 0..n_in-1. As in the
    listing the loop runs at least once unless `max_iters` is 0.
    """
    is_unit = (node_kind == KIND_OUTPUT) | (node_kind == KIND_HIDDEN)
    y0 = jnp.where(is_unit, 0.5, jnp.where(node_kind == KIND_BIAS, 1.0, 0.0))
    y0 = y0.astype(w.dtype).at[: inputs.shape[-1]].set(inputs.astype(w.dtype))

    def cond(carry: tuple[jax.Array, jax.Array, jax.Array]) -> jax.Array:
        """Continue while some node still moves and the cap is not reached."""
        _, it, done = carry
        return (~done) & (it < max_iters)

    def body(carry: tuple[jax.Array, jax.Array, jax.Array]):
        """One synchronous update of all hidden and output nodes."""
        y, it, _ = carry
        y_new = jnp.where(is_unit, jax.nn.sigmoid(y @ w), y)
        done = jnp.all(jnp.abs(y_new - y) < no_change_threshold)
        return y_new, it + 1, done

    y, iters, _ = lax.while_loop(cond, body, (y0, jnp.int32(0), jnp.bool_(False)))
    return y, iters


def activate(
    w: jax.Array,
    node_kind: jax.Array,
    inputs: jax.Array,
    max_iters: jax.Array | int,
    no_change_threshold: float = 1e-3,
) -> jax.Array:
    """All node outputs `y [N]` after relaxation; outputs: slots n_in+1..n_in+n_out."""
    return relax(w, node_kind, inputs, max_iters, no_change_threshold)[0]


def forward(genome: Genome, inputs: jax.Array, params: NeatParams) -> jax.Array:
    """Network outputs `[n_out]` of one genome for `inputs [n_in]`."""
    y = activate(
        dense_weights(genome),
        genome.node_kind,
        inputs,
        max_iterations(genome, params.iters_per_connection),
        params.no_change_threshold,
    )
    return y[output_slots(params)]

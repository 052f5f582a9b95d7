"""TD rules: how a lane's network learns from one transition (SPEC §4).

A rule is a pair of pure functions in the optax style (:class:`TDRule`):

- ``init(forward, memo) -> memo``: what the rule keeps of a step's forward pass
  for the update of the transition that step starts (a NamedTuple of ``[L, ...]``
  arrays), given what it kept before (``None`` when the lanes are created);
- ``update(net, memo, error, hp) -> (w, bound, memo)``: the lanes' new dense
  weights, an upper bound on each lane's largest |Δw| (the engine adds it to a
  bound on |w| instead of scanning every weight for NaN/inf), and the memo after
  the update.

A lane starts every episode with a zero memo, so a rule may carry state across an
episode's steps (``carries``: the engine then zeroes it at each start).

:func:`seed_rule` is the thesis' backprop (listing ``backpropagation``),
:func:`trace_rule` the same gradient with an accumulating eligibility trace
(naive Q(λ)), :func:`autodiff_rule` the semi-gradient of ½(target/c − y_a)²
through an unrolled relaxation, applied with optax SGD, and :func:`off_rule` no
learning (NEAT alone, the TD ablation's baseline). :func:`make_rule` picks one,
once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from neatq_jax.genome.layout import KIND_BIAS, KIND_HIDDEN, KIND_OUTPUT
from neatq_jax.neatq.params import Hyper


class Forward(NamedTuple):
    """The lanes' forward pass at one step."""

    obs: jax.Array  # [L, n_in] network inputs
    y: jax.Array  # [L, N] node outputs after relaxation


class LaneNets(NamedTuple):
    """The networks the lanes are playing, batched ``[L]``."""

    w: jax.Array  # [L, N, N] dense weights w[from, to]
    mask: jax.Array  # [L, N, N] bool, enabled links
    node_kind: jax.Array  # [L, N]
    max_iters: jax.Array  # [L] relaxation cap
    num_hidden: jax.Array  # [L]


class TDError(NamedTuple):
    """One transition's TD error per lane ``[L]``."""

    out_slot: jax.Array  # int32 node slot of the credited action's output
    target_over_c: jax.Array  # (r + γ max Q(s')) / c, or r / c after a terminal step
    alpha: jax.Array  # the individual's step α
    delta: jax.Array  # α (target / c − y_a)


class TDRule(NamedTuple):
    """A TD rule as an ``init``/``update`` pair (see the module docstring)."""

    init: Callable[[Forward, Any], Any]
    update: Callable[[LaneNets, Any, TDError, Hyper],
                     tuple[jax.Array, jax.Array, Any]]
    carries: bool = False  # the memo holds state across an episode's steps


class SeedMemo(NamedTuple):
    """The seed rule needs the node outputs at the transition's first state."""

    y: jax.Array  # [L, N]


class TraceMemo(NamedTuple):
    """The trace rule: the node outputs at the transition's first state and the
    lanes' eligibility traces."""

    y: jax.Array  # [L, N]
    trace: jax.Array  # [L, N, N], zero off the enabled links


class AutodiffMemo(NamedTuple):
    """The autodiff rule re-runs the forward pass on the first observation."""

    obs: jax.Array  # [L, n_in]


def seed_update(
    w: jax.Array,
    mask: jax.Array,
    y_old: jax.Array,
    out_slot: jax.Array,
    delta: jax.Array,
    num_hidden: jax.Array,
    learning_rate: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """The thesis' backprop rule (listing ``backpropagation``, eqs 2.9–2.12), batched.

    Shapes, with a leading batch ``[B]`` on every argument: ``w [B, N, N]``
    (``w[from, to]``), ``mask [B, N, N]`` enabled links, ``y_old [B, N]`` node
    outputs at the previous state, ``out_slot [B]`` the credited output's slot,
    ``delta [B]`` = α (target / c − y_a), ``num_hidden [B]`` hidden nodes. The
    error spreads backwards ``num_hidden + 1`` times through ``w`` with the
    output's self-weight set to 1; then Δw_ij = N · d_j · y_j (1 − y_j) · y_i on
    enabled links only. Returns the new ``w`` (other entries unchanged) and
    ``[B]`` bounds on each lane's largest |Δw| (NaN if the update is not finite).
    """
    grad, g = seed_gradient(w, y_old, out_slot, delta, num_hidden)
    bound = learning_rate * jnp.max(jnp.abs(y_old), -1) * jnp.max(jnp.abs(g), -1)
    return jnp.where(mask, w + learning_rate * grad, w), bound


def seed_gradient(
    w: jax.Array,
    y_old: jax.Array,
    out_slot: jax.Array,
    delta: jax.Array,
    num_hidden: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """The backprop rule's step direction ``[B, N, N]`` before the factor N (and the
    spread error times the sigmoid's slope, ``g [B, N]``); shapes as
    :func:`seed_update`. It is linear in ``delta``: with ``delta = 1`` it is the
    rule's gradient of the credited output y_a."""
    b, n = w.shape[0], w.shape[-1]
    rows = jnp.arange(b)
    is_out = jnp.arange(n)[None, :] == out_slot[:, None]
    d = jnp.where(is_out, delta[:, None], 0.0).astype(w.dtype)
    # With w[out, out] read as 1; added as a correction so w is never copied.
    self_fix = 1.0 - w[rows, out_slot, out_slot]

    def spread(i, d):
        moved = jnp.einsum("bij,bj->bi", w, d)
        moved = moved + jnp.where(is_out, (self_fix * d[rows, out_slot])[:, None], 0.0)
        return jnp.where((i <= num_hidden)[:, None], moved, d)

    # The loop is not vmapped, so its trip count is the batch's largest need.
    d = jax.lax.fori_loop(0, jnp.max(num_hidden) + 1, spread, d)
    g = d * y_old * (1.0 - y_old)
    return y_old[:, :, None] * g[:, None, :], g


def seed_rule() -> TDRule:
    """The listing's backprop rule (``td_update = "seed"``)."""

    def init(forward: Forward, _memo: Any) -> SeedMemo:
        return SeedMemo(forward.y)

    def update(nets: LaneNets, memo: SeedMemo, err: TDError, hp: Hyper):
        w, bound = seed_update(nets.w, nets.mask, memo.y, err.out_slot, err.delta,
                               nets.num_hidden, hp.learning_rate)
        return w, bound, memo

    return TDRule(init, update)


def trace_rule(trace_decay: float) -> TDRule:
    """The backprop rule with an accumulating eligibility trace (``td_update =
    "seed"`` with ``trace_decay`` λ > 0; naive Q(λ): exploration does not cut it).

    Per transition: e ← γλ e + ∇y_a (the seed rule's gradient, on enabled links),
    then w ← w + N δ e, with δ = α (target / c − y_a) as in the seed rule. With
    λ = 0 this is the seed rule.
    """

    def init(forward: Forward, memo: TraceMemo | None) -> TraceMemo:
        y = forward.y
        if memo is None:
            return TraceMemo(y, jnp.zeros((*y.shape, y.shape[-1]), y.dtype))
        return memo._replace(y=y)

    def update(nets: LaneNets, memo: TraceMemo, err: TDError, hp: Hyper):
        ones = jnp.ones_like(err.delta)
        grad, _ = seed_gradient(nets.w, memo.y, err.out_slot, ones, nets.num_hidden)
        dtype = nets.w.dtype
        decay = jnp.asarray(hp.gamma, dtype) * trace_decay
        trace = jnp.where(nets.mask, decay * memo.trace + grad, 0.0)
        step = (jnp.asarray(hp.learning_rate, dtype) * err.delta)[:, None, None]
        bound = jnp.abs(step[:, 0, 0]) * jnp.max(jnp.abs(trace), (-2, -1))
        w = jnp.where(nets.mask, nets.w + step * trace, nets.w)
        return w, bound, memo._replace(trace=trace)

    return TDRule(init, update, carries=True)


def relax_unrolled(
    w: jax.Array,
    node_kind: jax.Array,
    inputs: jax.Array,
    max_iters: jax.Array,
    iters: int,
    no_change_threshold: float,
) -> jax.Array:
    """Differentiable relaxation: ``iters`` synchronous updates, frozen once converged.

    Same semantics as :func:`neatq_jax.genome.network.relax` when it converges in
    ``iters`` iterations; one network, returns node outputs ``[N]``.
    """
    is_unit = (node_kind == KIND_OUTPUT) | (node_kind == KIND_HIDDEN)
    bias = jnp.where(node_kind == KIND_BIAS, 1.0, 0.0)
    y0 = jnp.where(is_unit, 0.5, bias).astype(w.dtype)
    y0 = y0.at[: inputs.shape[-1]].set(inputs.astype(w.dtype))

    def body(carry, i):
        y, done = carry
        y_new = jnp.where(is_unit, jax.nn.sigmoid(y @ w), y)
        moved = jax.lax.stop_gradient(jnp.max(jnp.abs(y_new - y)))
        y = jnp.where(done, y, y_new)
        done = done | (moved < no_change_threshold) | (i + 1 >= max_iters)
        return (y, done), None

    steps = jnp.arange(iters, dtype=jnp.int32)
    (y, _), _ = jax.lax.scan(body, (y0, max_iters <= 0), steps)
    return y


def autodiff_update(
    w: jax.Array,
    mask: jax.Array,
    node_kind: jax.Array,
    obs_old: jax.Array,
    max_iters: jax.Array,
    out_slot: jax.Array,
    target_over_c: jax.Array,
    alpha: jax.Array,
    learning_rate: jax.Array | float,
    iters: int,
    no_change_threshold: float,
) -> jax.Array:
    """Semi-gradient TD step of one network: grad of ½(target/c − y_a)² w.r.t. the
    enabled weights ``w [N, N]``, through the unrolled relaxation at ``obs_old``;
    applied with optax SGD at learning rate α · N. Returns the new ``w``."""

    def loss(w):
        y = relax_unrolled(w, node_kind, obs_old, max_iters, iters, no_change_threshold)
        return 0.5 * (jax.lax.stop_gradient(target_over_c) - y[out_slot]) ** 2

    grad = jnp.where(mask, jax.grad(loss)(w), 0.0)
    sgd = optax.sgd(learning_rate)  # stateless: init costs nothing
    updates, _ = sgd.update(alpha * grad, sgd.init(w))
    return optax.apply_updates(w, updates)


def autodiff_rule(iters: int, no_change_threshold: float) -> TDRule:
    """``td_update = "autodiff"``: :func:`autodiff_update` on every lane."""

    def init(forward: Forward, _memo: Any) -> AutodiffMemo:
        return AutodiffMemo(forward.obs)

    def update(nets: LaneNets, memo: AutodiffMemo, err: TDError, hp: Hyper):
        def one(w, m, kind, obs, it, slot, target, alpha):
            return autodiff_update(w, m, kind, obs, it, slot, target, alpha,
                                   hp.learning_rate, iters, no_change_threshold)

        w = jax.vmap(one)(nets.w, nets.mask, nets.node_kind, memo.obs,
                          nets.max_iters, err.out_slot, err.target_over_c, err.alpha)
        # The whole step's |Δw| is unknown without a pass over w: bound |w| itself.
        change = jnp.max(jnp.abs(w - nets.w), (-2, -1))
        return w, change, memo

    return TDRule(init, update)


def off_rule() -> TDRule:
    """No learning (``td_update = "off"``): the weights never change.

    The seed rule with α = 0 (``alpha0 = 0``) plays the same episodes, its every
    step being ``w + 0``, but still computes them; without the update XLA drops
    the TD phase of the step (and fuses the rest differently, so a return may
    differ in its last bit).
    """

    def init(forward: Forward, _memo: Any) -> None:
        return None

    def update(nets: LaneNets, memo: None, err: TDError, hp: Hyper):
        return nets.w, jnp.zeros_like(err.delta), memo

    return TDRule(init, update)


def make_rule(td_update: str, autodiff_iters: int, no_change_threshold: float,
              trace_decay: float = 0.0) -> TDRule:
    """The TD rule named by ``td_update`` (``"seed"``, ``"autodiff"`` or
    ``"off"``); the seed rule with ``trace_decay`` λ > 0 is :func:`trace_rule`."""
    if trace_decay and td_update != "seed":
        raise ValueError("trace_decay > 0 needs td_update = 'seed'")
    if td_update == "seed":
        return trace_rule(trace_decay) if trace_decay else seed_rule()
    if td_update == "autodiff":
        return autodiff_rule(autodiff_iters, no_change_threshold)
    if td_update == "off":
        return off_rule()
    raise ValueError(f"unknown td_update {td_update!r}")

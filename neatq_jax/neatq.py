"""NEAT+Q engine: every network learns its Q-function online while it acts (SPEC §4).

One jitted call, :func:`run_generation`, plays a generation's whole episode budget
(``episodes_per_individual × P`` episodes) on ``L`` lanes. A lane runs one
individual's episode at a time on that individual's own dense weights ``[N, N]``;
the TD update changes those weights every step, and they are kept per individual
(``[P, N, N]``) across its episodes, so the caller can write them back into the
genomes (Lamarckian) or drop them (Darwinian).

Per lane and step, in the walker listing's order:

1. relax the network on the current observation: Q = c · outputs;
2. apply the pending TD update of the previous transition: target
   r + γ max Q(s′) (r alone after a terminal step), δ = α (target / c − y_a), by
   the thesis' backprop rule (``td_update = "seed"``) or by ``jax.grad`` of the
   semi-gradient loss through an unrolled relaxation (``"autodiff"``, applied
   with optax SGD);
3. choose the ε-greedy action and take an environment step.

A lane whose episode ended spends its next step on the pending update, writes
the weights back and starts its next individual (a "switch" step, not counted as
an environment step). Individuals are chosen by

- ``uniform``: lane i plays individual i, ``episodes_per_individual`` times;
- ``interval_estimation``: the first ``P`` episodes go to every individual once,
  in index order; after that every free lane takes the not-running individual with
  the highest upper bound μ + z σ / √e. With one lane this is exactly the
  listing's sequential IE. With ``L`` lanes, the choice sees only finished
  episodes and never gives one individual two concurrent episodes.

An episode whose state, Q-values or weights become NaN or inf ends at once with
return 0; its weights are not written back and it is counted. An episode that
meets the task's success criterion stops the generation and returns its
individual and learned weights.

**Selection groups** (``groups = G``): the population splits into G contiguous
groups of P / G individuals. Each group is a separate copy of the loop above
with L / G lanes, its own episode budget, its own IE ranking (over its own
members only) and its own stop at success; the reported solution is the first
group's (lowest index) that succeeded. Groups exchange nothing during the
generation, so they run in parallel over devices (``jax.shard_map`` over a
``"groups"`` mesh axis, :func:`group_mesh`) with no per-step communication, and
the result depends on G, never on the number of devices. The groups on one
device run one after another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from neatq_jax.devices import split_mesh
from neatq_jax.genome import network as net
from neatq_jax.genome.layout import KIND_HIDDEN, Population
from neatq_jax.genome.params import NeatParams

TD_UPDATES = ("seed", "autodiff")
SELECTIONS = ("interval_estimation", "uniform")
UNSET = jnp.int32(-1)
# Exploration noise is drawn for this many loop steps at once: on CPU each PRNG
# call is a rolled threefry loop whose fixed cost rivals a whole lane step.
NOISE_BLOCK = 64
# The seed rule tracks a bound on each lane's largest |w| instead of scanning w
# for NaN/inf every step; a bound past this counts as non-finite weights.
WEIGHT_LIMIT = 1e37


@dataclasses.dataclass(frozen=True)
class QParams:
    """NEAT+Q constants (walker listing defaults) and quirk switches; static."""

    epsilon: float = 0.05
    gamma: float = 0.9
    output_scale: float = 10.0  # c: Q = c · outputs
    learning_rate: float = 0.002  # N of the backprop rule
    alpha0: float = 0.9  # α = α0 (1 − e / anneal_episodes) while e < anneal_episodes
    anneal_episodes: int = 100
    td_update: str = "seed"
    autodiff_iters: int = 32  # unrolled relaxation length for td_update="autodiff"
    lamarckian: bool = True
    selection: str = "interval_estimation"
    episodes_per_individual: int = 20
    lanes: int = 0  # 0: one lane per individual
    ie_z: float = 1.2816
    credit_greedy_action: bool = False  # quirk: credit the greedy action
    no_terminal_update: bool = False  # quirk: never update on the terminal step
    ie_seed_formula: bool = False  # quirk: last return + z·std(e)/√e_i
    fitness_last_episode: bool = False  # quirk: fitness is the last episode's return
    groups: int = 1  # selection groups (see the module docstring)

    def num_lanes(self, pop_size: int) -> int:
        """Lanes actually used, all groups together: P for uniform selection."""
        if self.selection == "uniform" or self.lanes <= 0:
            return pop_size
        return min(self.lanes, pop_size)

    def check_groups(self, pop_size: int) -> None:
        """Raise ValueError unless the groups split P and the lanes evenly."""
        g = self.groups
        if g < 1:
            raise ValueError(f"groups must be at least 1, got {g}")
        if pop_size % g:
            raise ValueError(f"pop_size {pop_size} is not a multiple of groups {g}")
        if self.num_lanes(pop_size) % g:
            raise ValueError(
                f"{self.num_lanes(pop_size)} lanes cannot be split evenly over "
                f"{g} groups"
            )


class Task(NamedTuple):
    """A gymnax-style task: ``reset(key, p)`` and ``step_env(state, action, p)``.

    ``trace(state, info) -> [F]`` picks what to record at each step of the solving
    episode, whose trajectory is returned; ``params.max_steps`` bounds an episode.
    """

    reset: Callable[..., Any]
    step_env: Callable[..., Any]
    params: Any
    num_actions: int
    trace: Callable[[Any, dict[str, jax.Array]], jax.Array]


def learning_rate_schedule(episodes: jax.Array, qp: QParams) -> jax.Array:
    """Per-individual α = α0 (1 − e / 100) while e < 100, else 0 (e counts this one)."""
    e = episodes.astype(jnp.float32)
    alpha = qp.alpha0 * (1.0 - e / qp.anneal_episodes)
    return jnp.where(episodes < qp.anneal_episodes, alpha, 0.0)


def epsilon_greedy(
    q: jax.Array, u_explore: jax.Array, u_action: jax.Array, epsilon: float
) -> tuple[jax.Array, jax.Array]:
    """ε-greedy over ``q [A]``: returns (taken action, greedy action), int32."""
    greedy = jnp.argmax(q).astype(jnp.int32)
    random_action = jnp.minimum(
        jnp.floor(u_action * q.shape[-1]).astype(jnp.int32), q.shape[-1] - 1
    )
    return jnp.where(u_explore < epsilon, random_action, greedy), greedy


def seed_update(
    w: jax.Array,
    mask: jax.Array,
    y_old: jax.Array,
    out_slot: jax.Array,
    delta: jax.Array,
    num_hidden: jax.Array,
    learning_rate: float,
) -> tuple[jax.Array, jax.Array]:
    """The thesis' backprop rule (listing ``backpropagation``, eqs 2.9–2.12), batched.

    Shapes, with a leading batch ``[B]`` on every argument: ``w [B, N, N]``
    (``w[from, to]``), ``mask [B, N, N]`` enabled links, ``y_old [B, N]`` node
    outputs at the previous state, ``out_slot [B]`` the credited output's slot,
    ``delta [B]`` = α (target / c − y_a), ``num_hidden [B]`` hidden nodes. The
    error spreads backwards ``num_hidden + 1`` times through ``w`` with the
    output's self-weight set to 1; then Δw_ij = N · d_j · y_j (1 − y_j) · y_i on
    enabled links only. Returns the new ``w`` (other entries unchanged) and
    ``[B]`` bounds on each lane's largest |Δw| (NaN if the update is not finite),
    so the engine tracks finiteness without a pass over ``w``.
    """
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
    grad = y_old[:, :, None] * g[:, None, :]
    bound = learning_rate * jnp.max(jnp.abs(y_old), -1) * jnp.max(jnp.abs(g), -1)
    return jnp.where(mask, w + learning_rate * grad, w), bound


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
    ``iters`` iterations; returns node outputs ``[N]``.
    """
    is_unit = (node_kind == 2) | (node_kind == KIND_HIDDEN)
    y0 = jnp.where(is_unit, 0.5, jnp.where(node_kind == 4, 1.0, 0.0)).astype(w.dtype)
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
    qp: QParams,
    no_change_threshold: float,
) -> jax.Array:
    """Semi-gradient TD step: grad of ½(target/c − y_a)² w.r.t. enabled weights.

    The gradient flows through the unrolled relaxation at the previous
    observation ``obs_old``; it is masked to enabled links and applied with optax
    SGD at learning rate α · N. Returns the new ``w [N, N]``.
    """

    def loss(w):
        y = relax_unrolled(
            w, node_kind, obs_old, max_iters, qp.autodiff_iters, no_change_threshold
        )
        return 0.5 * (jax.lax.stop_gradient(target_over_c) - y[out_slot]) ** 2

    grad = jnp.where(mask, jax.grad(loss)(w), 0.0)
    sgd = optax.sgd(qp.learning_rate)  # stateless: init costs nothing
    updates, _ = sgd.update(alpha * grad, sgd.init(w))
    return optax.apply_updates(w, updates)


class GenerationResult(NamedTuple):
    """What one generation of NEAT+Q produced."""

    fitness: jax.Array  # [P] float32, ≥ 0
    episodes: jax.Array  # [P] int32 episodes each individual played
    mean_return: jax.Array  # [P] float32
    weights: jax.Array  # [P, N, N] learned dense weights
    env_steps: jax.Array  # int32 environment steps taken
    lane_steps: jax.Array  # int32 loop steps × lanes (utilisation denominator)
    episodes_done: jax.Array  # int32 finished episodes
    nan_episodes: jax.Array  # int32 episodes ended by NaN/inf
    solved: jax.Array  # bool: an episode met the success criterion
    solved_individual: jax.Array  # int32, −1 if not solved
    solved_weights: jax.Array  # [N, N] learned weights of the solver
    solved_return: jax.Array  # float32 return of the solving episode
    solved_state: Any  # task state at the end of the solving episode
    solved_trace: jax.Array  # [T, F] per-step ``task.trace`` of that episode
    solved_length: jax.Array  # int32 steps of that episode (rows of the trace)


class _Lanes(NamedTuple):
    ind: jax.Array  # [L] individual, −1 idle
    env: Any  # [L, ...] task state
    obs: jax.Array  # [L, n_in]
    w: jax.Array  # [L, N, N]
    mask: jax.Array  # [L, N, N] bool enabled links (loaded with the weights)
    w_bound: jax.Array  # [L] upper bound on max |w| (seed rule; NaN once non-finite)
    pending: jax.Array  # [L] bool: a transition awaits its TD update
    pending_terminal: jax.Array  # [L] bool: that transition was terminal
    reward: jax.Array  # [L] its reward
    obs_old: jax.Array  # [L, n_in] its observation (autodiff)
    y_old: jax.Array  # [L, N] node outputs at its observation (seed)
    credited: jax.Array  # [L] int32 credited action
    y_credited: jax.Array  # [L] raw output of the credited action
    ret: jax.Array  # [L] episode return so far
    ended: jax.Array  # [L] bool: the episode ended on the last step
    bad: jax.Array  # [L] bool: the episode hit NaN/inf
    length: jax.Array  # [L] int32 steps taken this episode
    trace: jax.Array  # [L, T, F] per-step record of this episode


class _Individuals(NamedTuple):
    w: jax.Array  # [P, N, N]
    episodes: jax.Array  # [P] int32
    ret_sum: jax.Array  # [P]
    ret_sq: jax.Array  # [P]
    last_ret: jax.Array  # [P]
    running: jax.Array  # [P] bool


class _Counts(NamedTuple):
    env_steps: jax.Array  # int32 environment steps taken
    lane_steps: jax.Array  # int32 loop steps × lanes
    episodes: jax.Array  # int32 finished episodes
    nan_episodes: jax.Array  # int32 episodes ended by NaN/inf


class _Solution(NamedTuple):
    found: jax.Array  # bool
    individual: jax.Array  # int32, −1 if none
    weights: jax.Array  # [N, N] learned weights at the moment of success
    ret: jax.Array  # float32 return of the solving episode
    state: Any  # task state then
    length: jax.Array  # int32 steps of the episode
    trace: jax.Array  # [T, F] per-step ``task.trace``


class _Carry(NamedTuple):
    lanes: _Lanes
    indiv: _Individuals
    started: jax.Array  # int32 episodes started
    k: jax.Array  # int32 loop step
    counts: _Counts
    solution: _Solution
    noise: jax.Array  # [NOISE_BLOCK, 2, L] uniforms: explore, random action


def group_mesh(groups: int) -> jax.sharding.Mesh | None:
    """The ``"groups"`` mesh for ``groups`` selection groups, or None on one device
    (see :func:`neatq_jax.devices.split_mesh`)."""
    return split_mesh(groups, "groups")


def run_generation(
    pop: Population,
    key: jax.Array,
    task: Task,
    neat: NeatParams,
    qp: QParams,
    mesh: jax.sharding.Mesh | None = None,
) -> GenerationResult:
    """Play one generation of NEAT+Q on ``pop`` ``[P]``; see the module docstring.

    ``key`` is a typed PRNG key. Jit with ``task``, ``neat``, ``qp`` and ``mesh``
    static. This is :func:`merge_groups` of :func:`run_groups`, in one program;
    with a ``mesh`` that program gathers the groups' results across devices, so a
    driver that splits groups over devices should run the two separately (see
    :func:`run_groups`).
    """
    return merge_groups(run_groups(pop, key, task, neat, qp, mesh))


def run_groups(
    pop: Population,
    key: jax.Array,
    task: Task,
    neat: NeatParams,
    qp: QParams,
    mesh: jax.sharding.Mesh | None = None,
) -> GenerationResult:
    """Play one generation on ``pop`` ``[P]``; every field gets a leading ``[G]``.

    The ``qp.groups`` selection groups run one after another, or with a ``mesh``
    (see :func:`group_mesh`) split over its devices; the result is the same either
    way. The program has no collectives, so a group that finishes early never
    waits on another: move the result to one device, then :func:`merge_groups`.
    """
    g, p_size = qp.groups, pop.node_kind.shape[0]
    qp.check_groups(p_size)
    lanes = qp.num_lanes(p_size) // g
    grouped = jax.tree.map(lambda x: x.reshape(g, -1, *x.shape[1:]), pop)
    keys = (
        key[None]  # one group: the same stream as an ungrouped loop
        if g == 1
        else jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(g))
    )

    def local(pops: Population, ks: jax.Array) -> GenerationResult:
        # One after another, not vmapped: each group's loop is then the same
        # program on any number of devices (bit-identical results), and a lane's
        # cost does not depend on how many lanes share a step.
        return jax.lax.map(
            lambda args: _run_group(*args[:2], task, neat, qp, lanes), (pops, ks)
        )

    if mesh is not None:
        spec = jax.sharding.PartitionSpec("groups")
        # No collectives inside, so varying-manual-axes checks add nothing here.
        local = jax.shard_map(
            local, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False
        )
    return local(grouped, keys)


def merge_groups(res: GenerationResult) -> GenerationResult:
    """One result from :func:`run_groups`' ``[G, ...]``: the first solving group's
    solution, summed counts, per-individual arrays ``[P, ...]`` in population
    order."""
    g, size = res.fitness.shape
    flat = lambda x: x.reshape(g * size, *x.shape[2:])  # noqa: E731
    first = jnp.argmax(res.solved)
    pick = lambda x: x[first]  # noqa: E731
    solved = jnp.any(res.solved)
    return GenerationResult(
        fitness=flat(res.fitness),
        episodes=flat(res.episodes),
        mean_return=flat(res.mean_return),
        weights=flat(res.weights),
        env_steps=jnp.sum(res.env_steps),
        lane_steps=jnp.sum(res.lane_steps),
        episodes_done=jnp.sum(res.episodes_done),
        nan_episodes=jnp.sum(res.nan_episodes),
        solved=solved,
        solved_individual=jnp.where(
            solved, first * size + pick(res.solved_individual), UNSET
        ),
        solved_weights=pick(res.solved_weights),
        solved_return=pick(res.solved_return),
        solved_state=jax.tree.map(pick, res.solved_state),
        solved_trace=pick(res.solved_trace),
        solved_length=pick(res.solved_length),
    )


def _run_group(
    pop: Population,
    key: jax.Array,
    task: Task,
    neat: NeatParams,
    qp: QParams,
    n_lanes: int,
) -> GenerationResult:
    """One group's episode loop over ``pop`` ``[P_g]`` on ``n_lanes`` lanes."""
    p_size = pop.node_kind.shape[0]
    budget = qp.episodes_per_individual * p_size
    n_in, out0 = neat.n_inputs, neat.n_inputs + 1
    c = qp.output_scale
    w_all = jax.vmap(net.dense_weights)(pop)
    mask_all = jax.vmap(_enabled_mask)(pop)
    kind_all = pop.node_kind
    iters_all = jax.vmap(net.max_iterations, (0, None))(pop, neat.iters_per_connection)
    hidden_all = jnp.sum(pop.node_kind == KIND_HIDDEN, axis=-1).astype(jnp.int32)
    lane_ids = jnp.arange(n_lanes, dtype=jnp.int32)

    def forward(w, ind, obs):
        return net.relax(
            w, kind_all[ind], obs, iters_all[ind], neat.no_change_threshold
        )[0]

    def choose(indiv: _Individuals, free: jax.Array, started: jax.Array):
        """Individuals for the free lanes (−1 when the budget is spent)."""
        if qp.selection == "uniform":
            ok = free & (indiv.episodes[lane_ids] < qp.episodes_per_individual)
            return jnp.where(ok, lane_ids, UNSET)
        e = jnp.maximum(indiv.episodes, 1).astype(jnp.float32)
        mean = indiv.ret_sum / e
        if qp.ie_seed_formula:
            spread = jnp.std(indiv.episodes.astype(jnp.float32))
            ucb = indiv.last_ret + qp.ie_z * spread / jnp.sqrt(e)
        else:
            var = jnp.maximum(indiv.ret_sq / e - mean**2, 0.0)
            ucb = mean + qp.ie_z * jnp.sqrt(var) / jnp.sqrt(e)
        unseen = indiv.episodes == 0
        order = jnp.arange(p_size, dtype=jnp.float32)
        # Unseen individuals first, in index order (the listing's first pass).
        score = jnp.where(unseen, 3e38 - order * 1e32, ucb)
        score = jnp.where(indiv.running, -jnp.inf, score)
        _, best = jax.lax.top_k(score, n_lanes)
        rank = jnp.cumsum(free.astype(jnp.int32)) - 1
        allowed = free & (started + rank < budget)
        return jnp.where(allowed, best[jnp.clip(rank, 0, n_lanes - 1)], UNSET)

    def start_lanes(lanes: _Lanes, indiv: _Individuals, new_ind, key, started):
        """Reset the lanes that got an individual; load its weights."""
        got = new_ind >= 0
        safe = jnp.maximum(new_ind, 0)
        obs0, env0 = jax.vmap(task.reset, (0, None))(
            jax.random.split(key, n_lanes), task.params
        )
        sel = lambda a, b: _where_lanes(got, a, b)  # noqa: E731
        w_start = indiv.w[safe]
        lanes = lanes._replace(
            ind=jnp.where(got, new_ind, lanes.ind),
            env=jax.tree.map(sel, env0, lanes.env),
            obs=sel(obs0, lanes.obs),
            w=sel(w_start, lanes.w),
            mask=sel(mask_all[safe], lanes.mask),
            w_bound=jnp.where(got, jnp.max(jnp.abs(w_start), (-2, -1)), lanes.w_bound),
            pending=lanes.pending & ~got,
            ret=jnp.where(got, 0.0, lanes.ret),
            length=jnp.where(got, 0, lanes.length),
            ended=lanes.ended & ~got,
            bad=lanes.bad & ~got,
        )
        # Scatter via segment_sum: idle lanes add 0 to a dummy index.
        add = jax.ops.segment_sum(got.astype(jnp.int32), safe, p_size)
        indiv = indiv._replace(
            episodes=indiv.episodes + add, running=indiv.running | (add > 0)
        )
        return lanes, indiv, started + jnp.sum(got, dtype=jnp.int32)

    def finish_lanes(lanes: _Lanes, indiv: _Individuals, fin: jax.Array):
        """Write back the weights and returns of the lanes ``fin`` [L]."""
        safe = jnp.maximum(lanes.ind, 0)
        ret = jnp.where(lanes.bad, 0.0, lanes.ret)
        keep = fin & ~lanes.bad
        w_new = indiv.w.at[jnp.where(keep, safe, p_size)].set(lanes.w, mode="drop")
        seg = lambda x: jax.ops.segment_sum(jnp.where(fin, x, 0.0), safe, p_size)  # noqa: E731
        finished = jax.ops.segment_sum(fin.astype(jnp.int32), safe, p_size) > 0
        last = jax.ops.segment_sum(jnp.where(fin, ret, 0.0), safe, p_size)
        indiv = indiv._replace(
            w=w_new,
            ret_sum=indiv.ret_sum + seg(ret),
            ret_sq=indiv.ret_sq + seg(ret * ret),
            last_ret=jnp.where(finished, last, indiv.last_ret),
            running=indiv.running & ~finished,
        )
        nans = jnp.sum(fin & lanes.bad, dtype=jnp.int32)
        lanes = lanes._replace(
            ind=jnp.where(fin, UNSET, lanes.ind), ended=lanes.ended & ~fin
        )
        return lanes, indiv, jnp.sum(fin, dtype=jnp.int32), nans

    def step(carry: _Carry) -> _Carry:
        lanes, indiv, started, k = carry.lanes, carry.indiv, carry.started, carry.k
        noise = jax.lax.cond(
            k % NOISE_BLOCK == 0,
            lambda: draw_noise(k // NOISE_BLOCK),
            lambda: carry.noise,
        )
        u_explore, u_action = noise[k % NOISE_BLOCK]
        active = lanes.ind >= 0
        safe = jnp.maximum(lanes.ind, 0)

        # 1. Forward pass on the current observation.
        y = jax.vmap(forward)(lanes.w, safe, lanes.obs)
        y_out = y[:, out0 : out0 + task.num_actions]
        q = c * y_out

        # 2. The pending TD update of the previous transition.
        alpha = learning_rate_schedule(indiv.episodes[safe], qp)
        bootstrap = jnp.where(lanes.pending_terminal, 0.0, qp.gamma * jnp.max(q, -1))
        target = lanes.reward + bootstrap
        delta = alpha * (target / c - lanes.y_credited)
        do_update = active & lanes.pending & ~lanes.bad
        if qp.no_terminal_update:
            do_update = do_update & ~lanes.pending_terminal
        w_bound = lanes.w_bound
        if qp.td_update == "seed":
            w_upd, step_bound = seed_update(
                lanes.w,
                lanes.mask,
                lanes.y_old,
                out0 + lanes.credited,
                delta,
                hidden_all[safe],
                qp.learning_rate,
            )
            w_bound = w_bound + jnp.where(do_update, step_bound, 0.0)
        else:
            w_upd = jax.vmap(
                lambda w, m, kd, o, it, s, t, a: autodiff_update(
                    w, m, kd, o, it, s, t, a, qp, neat.no_change_threshold
                )
            )(
                lanes.w,
                lanes.mask,
                kind_all[safe],
                lanes.obs_old,
                iters_all[safe],
                out0 + lanes.credited,
                target / c,
                alpha,
            )
        w = _where_lanes(do_update, w_upd, lanes.w)
        lanes = lanes._replace(
            w=w, w_bound=w_bound, pending=lanes.pending & ~do_update
        )
        if qp.td_update == "seed":
            weights_ok = w_bound < WEIGHT_LIMIT  # False for NaN too
        else:
            weights_ok = jnp.all(jnp.isfinite(w), (-2, -1))

        # 3. Act: lanes mid-episode take an ε-greedy environment step.
        acting = active & ~lanes.ended
        taken, greedy = jax.vmap(epsilon_greedy, (0, 0, 0, None))(
            q, u_explore, u_action, qp.epsilon
        )
        credited = greedy if qp.credit_greedy_action else taken
        obs2, env2, reward, terminated, truncated, info = jax.vmap(
            task.step_env, (0, 0, None)
        )(lanes.env, taken, task.params)
        finite = (
            jnp.all(jnp.isfinite(obs2), -1)
            & jnp.all(jnp.isfinite(q), -1)
            & weights_ok
            & jnp.isfinite(reward)
        )
        bad = acting & ~finite
        ended = terminated | truncated | bad
        sel = lambda a, b: _where_lanes(acting, a, b)  # noqa: E731
        success = acting & info["success"] & finite
        row = jnp.where(acting, lanes.length, max_steps)  # out of range: dropped
        record = jax.vmap(task.trace)(env2, info).astype(jnp.float32)
        trace = lanes.trace.at[lane_ids, row].set(record, mode="drop")
        lanes = lanes._replace(
            env=jax.tree.map(sel, env2, lanes.env),
            obs=sel(obs2, lanes.obs),
            pending=jnp.where(acting, ~bad, lanes.pending),
            pending_terminal=jnp.where(acting, terminated, lanes.pending_terminal),
            reward=jnp.where(acting, reward, lanes.reward),
            obs_old=sel(lanes.obs, lanes.obs_old),
            y_old=sel(y, lanes.y_old),
            credited=jnp.where(acting, credited, lanes.credited),
            y_credited=jnp.where(
                acting,
                jnp.take_along_axis(y_out, credited[:, None], 1)[:, 0],
                lanes.y_credited,
            ),
            ret=lanes.ret + jnp.where(acting & finite, reward, 0.0),
            length=lanes.length + acting.astype(jnp.int32),
            trace=trace,
            ended=lanes.ended | (acting & ended),
            bad=lanes.bad | bad,
        )
        solution = _record_solution(carry.solution, success, lanes)

        # 4. Lanes that ended on the previous step switch individuals now.
        switching = active & ~acting

        def switch(args):
            lanes, indiv, started = args
            lanes, indiv, fin, nans = finish_lanes(lanes, indiv, switching)
            new_ind = choose(indiv, lanes.ind < 0, started)
            k_reset = jax.random.fold_in(key_resets, k)
            lanes, indiv, started = start_lanes(lanes, indiv, new_ind, k_reset, started)
            return lanes, indiv, started, fin, nans

        def stay(args):
            return (*args, jnp.int32(0), jnp.int32(0))

        # Most steps of long episodes switch nothing: skip the selection then.
        idle_with_budget = jnp.any(lanes.ind < 0) & (started < budget)
        lanes, indiv, started, fin, nans = jax.lax.cond(
            jnp.any(switching) | idle_with_budget, switch, stay, (lanes, indiv, started)
        )
        counts = carry.counts
        counts = _Counts(
            env_steps=counts.env_steps + jnp.sum(acting, dtype=jnp.int32),
            lane_steps=counts.lane_steps + n_lanes,
            episodes=counts.episodes + fin,
            nan_episodes=counts.nan_episodes + nans,
        )
        return _Carry(lanes, indiv, started, k + 1, counts, solution, noise)

    def cond(carry: _Carry) -> jax.Array:
        busy = jnp.any(carry.lanes.ind >= 0) | (carry.started < budget)
        return ~carry.solution.found & busy

    env_proto = task.reset(jax.random.key(0), task.params)[1]
    n_nodes = w_all.shape[-1]
    max_steps = task.params.max_steps
    info_proto = task.step_env(env_proto, jnp.int32(0), task.params)[-1]
    trace_shape = (max_steps, task.trace(env_proto, info_proto).shape[-1])
    zeros_l = jnp.zeros((n_lanes,), jnp.float32)
    false_l = jnp.zeros((n_lanes,), jnp.bool_)
    lanes = _Lanes(
        ind=jnp.full((n_lanes,), UNSET),
        env=jax.tree.map(lambda x: jnp.broadcast_to(x, (n_lanes, *x.shape)), env_proto),
        obs=jnp.zeros((n_lanes, n_in), jnp.float32),
        w=jnp.zeros((n_lanes, n_nodes, n_nodes), jnp.float32),
        mask=jnp.zeros((n_lanes, n_nodes, n_nodes), jnp.bool_),
        w_bound=zeros_l,
        pending=false_l,
        pending_terminal=false_l,
        reward=zeros_l,
        obs_old=jnp.zeros((n_lanes, n_in), jnp.float32),
        y_old=jnp.zeros((n_lanes, n_nodes), jnp.float32),
        credited=jnp.zeros((n_lanes,), jnp.int32),
        y_credited=zeros_l,
        ret=zeros_l,
        ended=false_l,
        bad=false_l,
        length=jnp.zeros((n_lanes,), jnp.int32),
        trace=jnp.zeros((n_lanes, *trace_shape), jnp.float32),
    )
    indiv = _Individuals(
        w=w_all,
        episodes=jnp.zeros((p_size,), jnp.int32),
        ret_sum=jnp.zeros((p_size,), jnp.float32),
        ret_sq=jnp.zeros((p_size,), jnp.float32),
        last_ret=jnp.zeros((p_size,), jnp.float32),
        running=jnp.zeros((p_size,), jnp.bool_),
    )
    k_first, key_resets, key_noise = jax.random.split(key, 3)

    def draw_noise(block: jax.Array) -> jax.Array:
        key_block = jax.random.fold_in(key_noise, block)
        return jax.random.uniform(key_block, (NOISE_BLOCK, 2, n_lanes))
    everyone = jnp.ones((n_lanes,), jnp.bool_)
    lanes, indiv, started = start_lanes(
        lanes, indiv, choose(indiv, everyone, jnp.int32(0)), k_first, jnp.int32(0)
    )
    zero = jnp.int32(0)
    solution = _Solution(
        found=jnp.bool_(False),
        individual=UNSET,
        weights=jnp.zeros((n_nodes, n_nodes), jnp.float32),
        ret=jnp.float32(0.0),
        state=env_proto,
        length=zero,
        trace=jnp.zeros(trace_shape, jnp.float32),
    )
    carry = _Carry(lanes, indiv, started, zero,
                   _Counts(zero, zero, zero, zero), solution,
                   jnp.zeros((NOISE_BLOCK, 2, n_lanes), jnp.float32))
    out = jax.lax.while_loop(cond, step, carry)
    indiv, counts, sol = out.indiv, out.counts, out.solution
    e = jnp.maximum(indiv.episodes, 1).astype(jnp.float32)
    mean_return = indiv.ret_sum / e
    raw = indiv.last_ret if qp.fitness_last_episode else mean_return
    fitness = jnp.maximum(jnp.where(indiv.episodes > 0, raw, 0.0), 0.0)
    return GenerationResult(
        fitness=fitness,
        episodes=indiv.episodes,
        mean_return=mean_return,
        weights=indiv.w,
        env_steps=counts.env_steps,
        lane_steps=counts.lane_steps,
        episodes_done=counts.episodes,
        nan_episodes=counts.nan_episodes,
        solved=sol.found,
        solved_individual=sol.individual,
        solved_weights=sol.weights,
        solved_return=sol.ret,
        solved_state=sol.state,
        solved_trace=sol.trace,
        solved_length=sol.length,
    )


def _record_solution(sol: _Solution, success: jax.Array, lanes: _Lanes) -> _Solution:
    """Keep the first lane whose episode met the success criterion ``[L]``."""

    def record(sol: _Solution) -> _Solution:
        first = jnp.argmax(success)
        pick = lambda lane_array: lane_array[first]  # noqa: E731
        return _Solution(
            found=jnp.bool_(True),
            individual=pick(lanes.ind),
            weights=pick(lanes.w),
            ret=pick(lanes.ret),
            state=jax.tree.map(pick, lanes.env),
            length=pick(lanes.length),
            trace=pick(lanes.trace),
        )

    # A cond, not a select: a per-step select would copy the lanes' traces.
    return jax.lax.cond(jnp.any(success) & ~sol.found, record, lambda s: s, sol)


def _enabled_mask(genome: Population) -> jax.Array:
    """Bool ``[N, N]``: True where an enabled connection gene links from → to."""
    n = genome.node_kind.shape[-1]
    live = (genome.conn_enabled & genome.conn_used).astype(jnp.int32)
    count = jnp.zeros((n, n), jnp.int32).at[genome.conn_src, genome.conn_dst].add(live)
    return count > 0


def _where_lanes(mask: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """``where`` with a per-lane ``mask [L]`` broadcast over trailing axes."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def apply_learned_weights(pop: Population, weights: jax.Array) -> Population:
    """Write dense ``weights [P, N, N]`` into the genomes' enabled genes."""
    return jax.vmap(net.write_back_weights)(pop, weights)


def inherit(pop: Population, res: GenerationResult, qp: QParams) -> Population:
    """The genomes NEAT reproduces from: Lamarckian writes the learned weights back,
    Darwinian keeps the evolved ones (learning only shaped this generation's fitness).
    """
    return apply_learned_weights(pop, res.weights) if qp.lamarckian else pop


def greedy_rollout(
    w: jax.Array,
    genome: Population,
    task: Task,
    neat: NeatParams,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Deterministic greedy rollout (ε = 0, no learning) of one network ``w [N, N]``;
    see :func:`policy_rollout`."""
    return policy_rollout(w, genome, task, neat, jax.random.key(0), jnp.float32(0.0))


def policy_rollout(
    w: jax.Array,
    genome: Population,
    task: Task,
    neat: NeatParams,
    key: jax.Array,
    epsilon: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One ε-greedy episode of a frozen network ``w [N, N]`` (no learning).

    Runs one whole episode from ``reset``, exploring with probability ``epsilon``
    (a scalar; 0 is greedy) with noise from ``key``. Returns ``task.trace`` rows
    ``[T, F]``, rewards ``[T]`` and a mask ``[T]`` of the steps taken before the
    episode ended (later rows repeat the final state with zero reward).
    """
    out0 = neat.n_inputs + 1
    iters = net.max_iterations(genome, neat.iters_per_connection)
    noise = jax.random.uniform(key, (task.params.max_steps, 2))

    def body(carry, u):
        obs, env, done = carry
        y = net.relax(w, genome.node_kind, obs, iters, neat.no_change_threshold)[0]
        q = y[out0 : out0 + task.num_actions]
        action, _ = epsilon_greedy(q, u[0], u[1], epsilon)
        obs2, env2, reward, term, trunc, info = task.step_env(env, action, task.params)
        row = task.trace(env2, info).astype(jnp.float32)
        keep = lambda a, b: jnp.where(done, b, a)  # noqa: E731
        env2 = jax.tree.map(keep, env2, env)
        return (keep(obs2, obs), env2, done | term | trunc), (
            row, jnp.where(done, 0.0, reward), ~done)

    obs0, env0 = task.reset(jax.random.key(0), task.params)
    _, (rows, rewards, live) = jax.lax.scan(
        body, (obs0, env0, jnp.bool_(False)), noise
    )
    return rows, rewards, live

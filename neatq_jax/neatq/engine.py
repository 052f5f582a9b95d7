"""One NEAT+Q generation as one compiled loop (SPEC §4).

:func:`run_generation` plays a generation's whole episode budget
(``episodes_per_individual × P`` episodes) on ``L`` lanes. A lane runs one
individual's episode at a time on that individual's own dense weights ``[N, N]``;
the TD rule changes them every step, and they are kept per individual
(``[P, N, N]``) across its episodes, so the trainer can write them into the
genomes (Lamarckian) or drop them (Darwinian, the listing).

Each loop step (:func:`_step`), in the walker listing's order:

1. :func:`_forward`: relax every lane's network on its observation: Q = c · y;
2. :func:`_learn`: the pending TD update of the previous transition, with target
   r + γ max Q(s′) (r alone after a terminal step), δ = α (target / c − y_a);
3. :func:`_act`: the ε-greedy action and one task transition;
4. :func:`_switch`: lanes whose episode ended on the previous step write their
   weights back and start the next individual the selector gives them (a switch
   step is not an environment step).

An episode whose state, reward, Q-values or weights become NaN or inf ends at
once with return 0; its weights are not written back, and it is counted. With
``success = "online"`` an episode that meets the task's test stops the
generation; its individual, learned weights and trace are the result's
:class:`Solution`.

**Selection groups** (``groups = G``): the population splits into G contiguous
groups; each is a separate copy of the loop on L / G lanes with its own budget,
its own IE ranking and its own stop at success (the reported solution is the
lowest-index group's). Groups exchange nothing during a generation, so
:func:`run_groups` runs them in parallel over a ``"groups"`` device mesh
(``jax.shard_map``) with no per-step communication; the result depends on G,
never on the number of devices.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from neatq_jax.devices import split_mesh
from neatq_jax.genome import network as net
from neatq_jax.genome.layout import KIND_HIDDEN, Population
from neatq_jax.genome.params import NeatParams
from neatq_jax.neatq import observe, selection
from neatq_jax.neatq.lanes import (
    Individuals,
    Lanes,
    empty_lanes,
    finish_lanes,
    start_lanes,
    where_lanes,
)
from neatq_jax.neatq.params import EngineConfig, Hyper, learning_rate_schedule
from neatq_jax.neatq.td import Forward, LaneNets, TDError, TDRule, make_rule
from neatq_jax.tasks import base

# Exploration noise is drawn for this many loop steps at once: on CPU each PRNG
# call is a rolled threefry loop whose fixed cost rivals a whole lane step.
NOISE_BLOCK = 64
# A bound on a lane's largest |w| past this counts as non-finite weights.
WEIGHT_LIMIT = 1e37


class Counts(NamedTuple):
    """What a generation (or group) did."""

    env_steps: jax.Array  # int32 environment steps taken
    lane_steps: jax.Array  # int32 loop steps × lanes (utilisation denominator)
    episodes: jax.Array  # int32 finished episodes
    nan_episodes: jax.Array  # int32 episodes ended by NaN/inf
    longest: jax.Array  # int32 steps of the longest finished episode
    best_return: jax.Array  # float32 best return of a finished episode
    progress: jax.Array  # float32 best ``task.progress`` at an episode's end
    capped: jax.Array  # int32 forward passes that ran the relaxation's whole cap


class Solution(NamedTuple):
    """The first episode that met the success test (``found`` False if none)."""

    found: jax.Array  # bool
    individual: jax.Array  # int32, −1 if none
    weights: jax.Array  # [N, N] learned weights at the moment of success
    ret: jax.Array  # float32 return of that episode
    length: jax.Array  # int32 its steps (rows of the trace)
    trace: jax.Array  # [T, F] its per-step record (tasks.base.trace_row)


class GenerationResult(NamedTuple):
    """What one generation of NEAT+Q produced."""

    fitness: jax.Array  # [P] float32 ≥ 0, shaped by EngineConfig.fitness
    score: jax.Array  # [P] float32 mean (or last) episode return, unshaped
    episodes: jax.Array  # [P] int32 episodes each individual played
    mean_return: jax.Array  # [P] float32
    weights: jax.Array  # [P, N, N] learned dense weights
    counts: Counts
    solution: Solution
    obs_sums: observe.ObsSums  # raw observations seen (for running scaling)


class Setup(NamedTuple):
    """Everything one group's loop closes over (static parts and group constants)."""

    task: Any
    params: Any
    spec: base.EpisodeSpec
    cfg: EngineConfig
    neat: NeatParams
    hp: Hyper
    rule: TDRule
    choose: selection.Selector
    scaling: observe.ObsScaling
    obs_stats: observe.ObsStats
    n_lanes: int
    masks: jax.Array  # [P, N, N] enabled links of each genome
    kinds: jax.Array  # [P, N]
    iters: jax.Array  # [P] relaxation caps
    hidden: jax.Array  # [P] hidden nodes
    key_resets: jax.Array
    key_noise: jax.Array
    key_steps: jax.Array


class Carry(NamedTuple):
    """The loop's state."""

    lanes: Lanes
    indiv: Individuals
    started: jax.Array  # int32 episodes started
    k: jax.Array  # int32 loop step
    counts: Counts
    solution: Solution
    noise: jax.Array  # [NOISE_BLOCK, 2, L] uniforms: explore, random action
    obs_sums: observe.ObsSums


def epsilon_greedy(
    q: jax.Array, u_explore: jax.Array, u_action: jax.Array, epsilon: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """ε-greedy over ``q [A]``: returns (taken action, greedy action), int32."""
    greedy = jnp.argmax(q).astype(jnp.int32)
    random_action = jnp.minimum(
        jnp.floor(u_action * q.shape[-1]).astype(jnp.int32), q.shape[-1] - 1
    )
    return jnp.where(u_explore < epsilon, random_action, greedy), greedy


def enabled_mask(genome: Population) -> jax.Array:
    """Bool ``[N, N]``: True where an enabled connection gene links from → to."""
    n = genome.node_kind.shape[-1]
    live = (genome.conn_enabled & genome.conn_used).astype(jnp.int32)
    count = jnp.zeros((n, n), jnp.int32).at[genome.conn_src, genome.conn_dst].add(live)
    return count > 0


def relax_net(w: jax.Array, kind: jax.Array, obs: jax.Array, iters: jax.Array,
              neat: NeatParams) -> tuple[jax.Array, jax.Array]:
    """Node outputs ``[N]`` of one network on inputs ``obs [n_in]`` and the
    relaxation sweeps it ran (int32 [])."""
    return net.relax(w, kind, obs, iters, neat.no_change_threshold)


def forward_net(w: jax.Array, kind: jax.Array, obs: jax.Array, iters: jax.Array,
                neat: NeatParams) -> jax.Array:
    """Node outputs ``[N]`` of one network on inputs ``obs [n_in]`` (relaxation)."""
    return relax_net(w, kind, obs, iters, neat)[0]


def _forward(s: Setup, lanes: Lanes
             ) -> tuple[Forward, jax.Array, jax.Array, jax.Array]:
    """Relax every lane's network: returns the forward pass, the raw action
    outputs ``[L, A]``, Q = c · outputs and how many lanes mid-episode ran the
    relaxation's whole cap (int32: networks that did not settle)."""
    safe = jnp.maximum(lanes.ind, 0)
    obs = observe.scale(lanes.obs, s.scaling, s.obs_stats)
    # The caps are read inside the vmap: gathered outside it (and passed in), XLA
    # at level 0 rounded a return differently.
    y, sweeps = jax.vmap(lambda w, i, o: relax_net(w, s.kinds[i], o, s.iters[i],
                                                   s.neat))(lanes.w, safe, obs)
    cap = s.iters[safe]
    out0 = s.neat.n_inputs + 1
    y_out = y[:, out0 : out0 + s.spec.num_actions]
    capped = (lanes.ind >= 0) & ~lanes.ended & (cap > 0) & (sweeps >= cap)
    return Forward(obs, y), y_out, q_values(y_out, s.cfg), jnp.sum(capped,
                                                                    dtype=jnp.int32)


def q_values(y_out: jax.Array, cfg: EngineConfig) -> jax.Array:
    """Q = c · outputs + b for outputs ``[..., A]`` (no addition when b = 0, so
    the thesis' programs are unchanged to the bit)."""
    q = cfg.output_scale * y_out
    return q if cfg.output_offset == 0 else q + cfg.output_offset


def _learn(s: Setup, lanes: Lanes, indiv: Individuals, q: jax.Array
           ) -> tuple[Lanes, jax.Array]:
    """Apply each lane's pending TD update; returns the lanes and whether their
    weights are still finite ``[L]``."""
    safe = jnp.maximum(lanes.ind, 0)
    c = s.cfg.output_scale
    alpha = learning_rate_schedule(indiv.stats.episodes[safe], s.hp)
    bootstrap = jnp.where(lanes.pending_terminal, 0.0, s.hp.gamma * jnp.max(q, -1))
    target = lanes.reward + bootstrap
    if s.cfg.output_offset:
        target = target - s.cfg.output_offset  # in output units: (target − b) / c
    delta = alpha * (target / c - lanes.y_credited)
    do_update = (lanes.ind >= 0) & lanes.pending & ~lanes.bad
    if s.cfg.no_terminal_update:
        do_update = do_update & ~lanes.pending_terminal
    nets = LaneNets(lanes.w, lanes.mask, s.kinds[safe], s.iters[safe], s.hidden[safe])
    out_slot = s.neat.n_inputs + 1 + lanes.credited
    w_upd, change, memo = s.rule.update(
        nets, lanes.memo, TDError(out_slot, target / c, alpha, delta), s.hp
    )
    w_bound = lanes.w_bound + jnp.where(do_update, change, 0.0)
    lanes = lanes._replace(
        w=where_lanes(do_update, w_upd, lanes.w),
        memo=jax.tree.map(lambda a, b: where_lanes(do_update, a, b), memo,
                          lanes.memo),
        w_bound=w_bound,
        pending=lanes.pending & ~do_update,
    )
    return lanes, w_bound < WEIGHT_LIMIT  # False for NaN too


class _Step(NamedTuple):
    """One transition of every lane (what :func:`_act` hands on)."""

    acting: jax.Array  # [L] bool: lanes mid-episode
    success: jax.Array  # [L] bool: the episode met the task's test now


def _act(s: Setup, lanes: Lanes, fwd: Forward, y_out: jax.Array, q: jax.Array,
         weights_ok: jax.Array, noise: jax.Array, k: jax.Array
         ) -> tuple[Lanes, _Step]:
    """The ε-greedy action and one transition on every lane mid-episode."""
    u_explore, u_action = noise[k % NOISE_BLOCK]
    acting = (lanes.ind >= 0) & ~lanes.ended
    taken, greedy = jax.vmap(epsilon_greedy, (0, 0, 0, None))(
        q, u_explore, u_action, s.hp.epsilon
    )
    credited = greedy if s.cfg.credit_greedy_action else taken
    keys = jax.random.split(jax.random.fold_in(s.key_steps, k), s.n_lanes)
    obs2, env2, reward, terminated, truncated, info = jax.vmap(
        lambda key, st, a: base.transition(s.task, key, st, a, s.params)
    )(keys, lanes.env, taken)
    finite = (jnp.all(jnp.isfinite(obs2), -1) & jnp.all(jnp.isfinite(q), -1)
              & weights_ok & jnp.isfinite(reward))
    bad = acting & ~finite
    # A task's own time limit ends its episodes; the static bound guards the rest.
    ended = terminated | truncated | bad | (lanes.length + 1 >= s.spec.max_steps)
    ret = lanes.ret + jnp.where(acting & finite, reward, 0.0)
    if s.spec.has_success:
        success = acting & info["success"] & finite
    else:
        success = acting & ended & ~bad & (ret >= s.hp.target_return)
    row = jnp.where(acting, lanes.length, s.spec.max_steps)  # out of range: dropped
    record = jax.vmap(lambda st, inf, o, a, r: base.trace_row(
        s.task, s.spec, st, inf, o, a, r))(env2, info, obs2, taken, reward)
    trace = lanes.trace.at[jnp.arange(s.n_lanes), row].set(record, mode="drop")

    def sel(a, b):
        return where_lanes(acting, a, b)

    lanes = lanes._replace(
        env=jax.tree.map(sel, env2, lanes.env),
        obs=sel(obs2, lanes.obs),
        pending=jnp.where(acting, ~bad, lanes.pending),
        pending_terminal=jnp.where(acting, terminated, lanes.pending_terminal),
        reward=jnp.where(acting, reward, lanes.reward),
        memo=jax.tree.map(sel, s.rule.init(fwd, lanes.memo), lanes.memo),
        credited=jnp.where(acting, credited, lanes.credited),
        y_credited=jnp.where(
            acting, jnp.take_along_axis(y_out, credited[:, None], 1)[:, 0],
            lanes.y_credited,
        ),
        ret=ret,
        length=lanes.length + acting.astype(jnp.int32),
        trace=trace,
        ended=lanes.ended | (acting & ended),
        bad=lanes.bad | bad,
    )
    return lanes, _Step(acting, success)


def _record_solution(sol: Solution, success: jax.Array, lanes: Lanes) -> Solution:
    """Keep the first lane whose episode met the success test ``[L]``."""

    def record(sol: Solution) -> Solution:
        first = jnp.argmax(success)
        return Solution(
            found=jnp.bool_(True),
            individual=lanes.ind[first],
            weights=lanes.w[first],
            ret=lanes.ret[first],
            length=lanes.length[first],
            trace=lanes.trace[first],
        )

    # A cond, not a select: a per-step select would copy the lanes' traces.
    return jax.lax.cond(jnp.any(success) & ~sol.found, record, lambda x: x, sol)


def _reset_lanes(s: Setup, key: jax.Array) -> tuple[jax.Array, Any]:
    """Fresh episodes for every lane: observations ``[L, n_obs]`` and states."""
    keys = jax.random.split(key, s.n_lanes)
    return jax.vmap(lambda k: base.reset(s.task, k, s.params))(keys)


def _switch(s: Setup, lanes: Lanes, indiv: Individuals, started: jax.Array,
            k: jax.Array, switching: jax.Array, counts: Counts
            ) -> tuple[Lanes, Individuals, jax.Array, Counts]:
    """Lanes that ended on the previous step write back and start anew."""
    ended_len = jnp.where(switching, lanes.length, 0)
    ended_ret = jnp.where(switching & ~lanes.bad, lanes.ret, -jnp.inf)
    progress = jnp.float32(0.0)
    if hasattr(s.task, "progress"):
        reached = jax.vmap(s.task.progress)(lanes.env).astype(jnp.float32)
        progress = jnp.max(jnp.where(switching, reached, 0.0))
    lanes, indiv, fin, nans = finish_lanes(lanes, indiv, switching)
    new_ind = s.choose(indiv.stats, lanes.ind < 0, started, s.hp)
    obs0, env0 = _reset_lanes(s, jax.random.fold_in(s.key_resets, k))
    lanes, indiv, n_started = start_lanes(lanes, indiv, new_ind, obs0, env0, s.masks)
    if s.rule.carries:  # a new episode's eligibility trace starts at zero
        lanes = lanes._replace(memo=jax.tree.map(
            lambda m: where_lanes(new_ind >= 0, jnp.zeros_like(m), m), lanes.memo))
    counts = counts._replace(
        episodes=counts.episodes + fin,
        nan_episodes=counts.nan_episodes + nans,
        longest=jnp.maximum(counts.longest, jnp.max(ended_len)),
        best_return=jnp.maximum(counts.best_return, jnp.max(ended_ret)),
        progress=jnp.maximum(counts.progress, progress),
    )
    return lanes, indiv, started + n_started, counts


def _noise(s: Setup, carry: Carry) -> jax.Array:
    """This block's exploration draws, drawn anew every NOISE_BLOCK steps."""

    def draw() -> jax.Array:
        key_block = jax.random.fold_in(s.key_noise, carry.k // NOISE_BLOCK)
        return jax.random.uniform(key_block, (NOISE_BLOCK, 2, s.n_lanes))

    return jax.lax.cond(carry.k % NOISE_BLOCK == 0, draw, lambda: carry.noise)


def _step(s: Setup, carry: Carry) -> Carry:
    """One loop step of every lane (module docstring)."""
    lanes, indiv, k = carry.lanes, carry.indiv, carry.k
    noise = _noise(s, carry)
    fwd, y_out, q, capped = _forward(s, lanes)
    obs_sums = carry.obs_sums
    if s.scaling.mode == "running":
        obs_sums = observe.accumulate(obs_sums, lanes.obs, (lanes.ind >= 0)
                                      & ~lanes.ended)
    lanes, weights_ok = _learn(s, lanes, indiv, q)
    lanes, st = _act(s, lanes, fwd, y_out, q, weights_ok, noise, k)
    switching = (lanes.ind >= 0) & ~st.acting

    def switch(args):
        return _switch(s, *args, k, switching, carry.counts)

    # Most steps of long episodes switch nothing: skip the selection then.
    budget_left = jnp.any(lanes.ind < 0) & (carry.started < _budget(s))
    lanes, indiv, started, counts = jax.lax.cond(
        jnp.any(switching) | budget_left, switch,
        lambda args: (*args, carry.counts), (lanes, indiv, carry.started),
    )
    # After the switch, which leaves acting (so succeeding) lanes as they are:
    # read before it, the lanes' weights were copied in both its branches.
    solution = _record_solution(carry.solution, st.success, lanes)
    counts = counts._replace(
        env_steps=counts.env_steps + jnp.sum(st.acting, dtype=jnp.int32),
        lane_steps=counts.lane_steps + s.n_lanes,
        capped=counts.capped + capped,
    )
    return Carry(lanes, indiv, started, k + 1, counts, solution, noise, obs_sums)


def _budget(s: Setup) -> int:
    """Episodes this group plays in a generation."""
    return s.cfg.episodes_per_individual * s.masks.shape[0]


def _init_carry(s: Setup, w_all: jax.Array, k_first: jax.Array) -> Carry:
    """Lanes loaded with their first individuals; empty records."""
    p_size, n_nodes = w_all.shape[0], w_all.shape[-1]
    obs0, env0 = _reset_lanes(s, k_first)
    proto = jax.tree.map(lambda x: x[0], env0)
    memo = s.rule.init(Forward(jnp.zeros((s.n_lanes, s.neat.n_inputs), jnp.float32),
                               jnp.zeros((s.n_lanes, n_nodes), jnp.float32)), None)
    trace_shape = (s.spec.max_steps, len(s.spec.trace_fields))
    lanes = empty_lanes(s.n_lanes, proto, s.spec.n_obs, n_nodes, memo, trace_shape)
    indiv = Individuals(w_all, selection.empty_stats(p_size))
    first = s.choose(indiv.stats, jnp.ones((s.n_lanes,), jnp.bool_), jnp.int32(0),
                     s.hp)
    lanes, indiv, started = start_lanes(lanes, indiv, first, obs0, env0, s.masks)
    zero = jnp.int32(0)
    counts = Counts(zero, zero, zero, zero, zero, jnp.float32(-jnp.inf),
                    jnp.float32(0.0), zero)
    solution = Solution(jnp.bool_(False), jnp.int32(selection.UNSET),
                        jnp.zeros((n_nodes, n_nodes), jnp.float32), jnp.float32(0.0),
                        zero, jnp.zeros(trace_shape, jnp.float32))
    noise = jnp.zeros((NOISE_BLOCK, 2, s.n_lanes), jnp.float32)
    return Carry(lanes, indiv, started, zero, counts, solution, noise,
                 observe.empty_sums(s.spec.n_obs))


def _setup(pop: Population, key: jax.Array, hp: Hyper, task: Any, params: Any,
           spec: base.EpisodeSpec, cfg: EngineConfig, neat: NeatParams,
           scaling: observe.ObsScaling, obs_stats: observe.ObsStats, n_lanes: int
           ) -> tuple[Setup, jax.Array]:
    """The group's constants and its first reset key."""
    p_size = pop.node_kind.shape[0]
    k_first, key_resets, key_noise = jax.random.split(key, 3)
    choose = selection.make_selector(cfg.selection, cfg.episodes_per_individual,
                                     p_size, n_lanes, cfg.ie_seed_formula)
    s = Setup(
        task=task, params=params, spec=spec, cfg=cfg, neat=neat, hp=hp,
        rule=make_rule(cfg.td_update, cfg.autodiff_iters, neat.no_change_threshold,
                       cfg.trace_decay),
        choose=choose, scaling=scaling, obs_stats=obs_stats, n_lanes=n_lanes,
        masks=jax.vmap(enabled_mask)(pop),
        kinds=pop.node_kind,
        iters=jax.vmap(net.max_iterations, (0, None))(pop, neat.iters_per_connection),
        hidden=jnp.sum(pop.node_kind == KIND_HIDDEN, axis=-1).astype(jnp.int32),
        key_resets=key_resets, key_noise=key_noise,
        key_steps=jax.random.fold_in(key, 3),
    )
    return s, k_first


def run_group(pop: Population, key: jax.Array, hp: Hyper, task: Any, params: Any,
              spec: base.EpisodeSpec, cfg: EngineConfig, neat: NeatParams,
              scaling: observe.ObsScaling, obs_stats: observe.ObsStats,
              n_lanes: int) -> GenerationResult:
    """One group's loop over ``pop [P_g]`` on ``n_lanes`` lanes (fitness unshaped:
    the population-wide shaping is :func:`merge_groups`')."""
    s, k_first = _setup(pop, key, hp, task, params, spec, cfg, neat, scaling,
                        obs_stats, n_lanes)
    carry = _init_carry(s, jax.vmap(net.dense_weights)(pop), k_first)

    def cond(c: Carry) -> jax.Array:
        busy = jnp.any(c.lanes.ind >= 0) | (c.started < _budget(s))
        # Only the online test stops a generation; the greedy one runs after it.
        return busy & ~c.solution.found if cfg.success == "online" else busy

    out = jax.lax.while_loop(cond, lambda c: _step(s, c), carry)
    stats = out.indiv.stats
    e = jnp.maximum(stats.episodes, 1).astype(jnp.float32)
    mean_return = stats.ret_sum / e
    raw = stats.last_ret if cfg.fitness_last_episode else mean_return
    score = jnp.where(stats.episodes > 0, raw, 0.0)
    return GenerationResult(score, score, stats.episodes, mean_return, out.indiv.w,
                            out.counts, out.solution, out.obs_sums)


def shape_fitness(score: jax.Array, episodes: jax.Array, mode: str) -> jax.Array:
    """NEAT's fitness ≥ 0 ``[P]`` from episode scores ``[P]`` (EngineConfig.fitness).

    ``clip``: negative scores count as 0 (the listing). ``shift``: minus the lowest
    score of the individuals that played. ``rank``: rank / (P − 1), ties by index.
    """
    played = episodes > 0
    if mode == "clip":
        return jnp.maximum(jnp.where(played, score, 0.0), 0.0)
    if mode == "shift":
        low = jnp.min(jnp.where(played, score, jnp.inf))
        return jnp.where(played, score - jnp.where(jnp.isfinite(low), low, 0.0), 0.0)
    if mode == "rank":
        ranks = jnp.argsort(jnp.argsort(jnp.where(played, score, -jnp.inf)))
        return ranks.astype(jnp.float32) / max(score.shape[0] - 1, 1)
    raise ValueError(f"unknown fitness shaping {mode!r}")


def group_mesh(groups: int) -> jax.sharding.Mesh | None:
    """The ``"groups"`` mesh for ``groups`` selection groups, or None on one device
    (see :func:`neatq_jax.devices.split_mesh`)."""
    return split_mesh(groups, "groups", "neatq.groups")


def run_groups(pop: Population, key: jax.Array, hp: Hyper, task: Any, params: Any,
               spec: base.EpisodeSpec, cfg: EngineConfig, neat: NeatParams,
               scaling: observe.ObsScaling = observe.NO_SCALING,
               obs_stats: observe.ObsStats | None = None,
               mesh: jax.sharding.Mesh | None = None) -> GenerationResult:
    """Play one generation on ``pop [P]``; every field gets a leading ``[G]``.

    Jit with ``task``, ``spec``, ``cfg``, ``neat``, ``scaling`` and ``mesh``
    static. The groups run one after another, or with a ``mesh`` split over its
    devices; the result is the same either way. The program has no collectives,
    so a group that finishes early never waits: move the result to one device,
    then :func:`merge_groups`.
    """
    g, p_size = cfg.groups, pop.node_kind.shape[0]
    cfg.check_groups(p_size)
    lanes = cfg.num_lanes(p_size) // g
    if obs_stats is None:
        obs_stats = observe.initial_stats(spec.n_obs)
    grouped = jax.tree.map(lambda x: x.reshape(g, -1, *x.shape[1:]), pop)
    keys = (
        key[None]  # one group: the same stream as an ungrouped loop
        if g == 1
        else jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(g))
    )

    def local(pops: Population, ks: jax.Array, hp: Hyper, params: Any,
              stats: observe.ObsStats) -> GenerationResult:
        # One after another, not vmapped: each group's loop is then the same
        # program on any number of devices (bit-identical results).
        return jax.lax.map(lambda a: run_group(a[0], a[1], hp, task, params, spec,
                                               cfg, neat, scaling, stats, lanes),
                           (pops, ks))

    if mesh is not None:
        spec_g = jax.sharding.PartitionSpec("groups")
        rep = jax.sharding.PartitionSpec()
        # No collectives inside, so varying-manual-axes checks add nothing here.
        local = jax.shard_map(local, mesh=mesh,
                              in_specs=(spec_g, spec_g, rep, rep, rep),
                              out_specs=spec_g, check_vma=False)
    return local(grouped, keys, hp, params, obs_stats)


def merge_groups(res: GenerationResult, fitness: str = "clip") -> GenerationResult:
    """One result from :func:`run_groups`' ``[G, ...]``: the first solving group's
    solution, summed counts, per-individual arrays ``[P, ...]`` in population order,
    fitness shaped over the whole population."""
    g, size = res.score.shape

    def flat(x):
        return x.reshape(g * size, *x.shape[2:])

    sol = res.solution
    first = jnp.argmax(sol.found)
    found = jnp.any(sol.found)
    solution = jax.tree.map(lambda x: x[first], sol)._replace(
        found=found,
        individual=jnp.where(found, first * size + sol.individual[first],
                             selection.UNSET),
    )
    c = res.counts
    counts = Counts(
        env_steps=jnp.sum(c.env_steps), lane_steps=jnp.sum(c.lane_steps),
        episodes=jnp.sum(c.episodes), nan_episodes=jnp.sum(c.nan_episodes),
        longest=jnp.max(c.longest), best_return=jnp.max(c.best_return),
        progress=jnp.max(c.progress), capped=jnp.sum(c.capped),
    )
    sums = jax.tree.map(lambda x: jnp.sum(x, 0), res.obs_sums)
    score, episodes = flat(res.score), flat(res.episodes)
    return GenerationResult(shape_fitness(score, episodes, fitness), score, episodes,
                            flat(res.mean_return), flat(res.weights), counts,
                            solution, sums)


def run_generation(pop: Population, key: jax.Array, hp: Hyper, task: Any,
                   params: Any, spec: base.EpisodeSpec, cfg: EngineConfig,
                   neat: NeatParams, scaling: observe.ObsScaling = observe.NO_SCALING,
                   obs_stats: observe.ObsStats | None = None) -> GenerationResult:
    """:func:`merge_groups` of :func:`run_groups` on one device, in one program."""
    res = run_groups(pop, key, hp, task, params, spec, cfg, neat, scaling, obs_stats)
    return merge_groups(res, cfg.fitness)


def apply_learned_weights(pop: Population, weights: jax.Array,
                          cap: float | jax.Array | None = None) -> Population:
    """Write dense ``weights [P, N, N]`` into the genomes' enabled genes,
    clipped to ±``cap`` if given."""
    return jax.vmap(net.write_back_weights, (0, 0, None))(pop, weights, cap)


def inherit(pop: Population, weights: jax.Array, lamarckian: bool,
            cap: float | jax.Array | None = None) -> Population:
    """The genomes NEAT reproduces from: Lamarckian writes the learned ``weights
    [P, N, N]`` back, clipped to ±``cap`` (``NeatParams.weight_cap``, as mutation
    clips; the weights used within the generation are not capped), Darwinian
    keeps the evolved ones (learning only shaped this generation's fitness)."""
    return apply_learned_weights(pop, weights, cap) if lamarckian else pop

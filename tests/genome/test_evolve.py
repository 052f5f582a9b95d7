"""ask/tell/evolve: determinism, fixed shapes, full genomes, innovations, XOR."""

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.experiments.xor import xor_fitness
from neatq_jax.genome import (
    INNOV_UNUSED,
    KIND_HIDDEN,
    NeatParams,
    NeatState,
    ask,
    capacity_note,
    capacity_summary,
    evolve,
    init,
    tell,
)
from neatq_jax.genome.evolve import _tell

# Same values as configs/smoke_xor.toml: the CLI test reuses the compiled tell.
SMALL = NeatParams(n_inputs=2, n_outputs=1, pop_size=40, n_max=8, c_max=16, s_max=8)
# Structural mutations always; no crossover so every child is its parent + mutations.
GROW = SMALL.replace(p_add_node=1.0, p_add_conn=1.0, p_crossover=0.0)
XOR = NeatParams(n_inputs=2, n_outputs=1, pop_size=150, n_max=24, c_max=64, s_max=16)


def _random_run(seed, params, generations):
    """States after each of `generations` tells on fitness = sum of weights²."""
    state = init(jax.random.key(seed), params)
    states = [state]
    for _ in range(generations):
        pop = ask(state)
        fitness = jnp.sum(pop.conn_weight**2, axis=1)
        state, metrics = tell(state, fitness, None, params)
        states.append(state)
    return states, metrics


def _assert_valid(pop, params):
    """Layout invariants of `layout.py` hold for every genome."""
    g = jax.tree.map(np.asarray, pop)
    n_nodes = g.node_active.sum(1)
    n_genes = g.conn_used.sum(1)
    slots_n, slots_c = np.arange(params.n_max), np.arange(params.c_max)
    assert (g.node_active == (slots_n < n_nodes[:, None])).all()  # prefixes
    assert (g.conn_used == (slots_c < n_genes[:, None])).all()
    assert (
        (g.node_kind == KIND_HIDDEN) == (g.node_active & (slots_n >= params.n_fixed))
    ).all()
    assert (g.conn_innov[~g.conn_used] == INNOV_UNUSED).all()
    k0 = params.n_initial_connections
    assert (g.conn_innov[:, :k0] == np.arange(k0)).all()
    for i in range(g.node_id.shape[0]):
        used = g.conn_used[i]
        assert (np.diff(g.conn_innov[i][used]) > 0).all()  # sorted, unique
        src, dst = g.conn_src[i][used], g.conn_dst[i][used]
        assert (src < n_nodes[i]).all() and (dst < n_nodes[i]).all()
        assert len(set(zip(src.tolist(), dst.tolist(), strict=True))) == used.sum()
        ids = g.node_id[i][: n_nodes[i]]
        assert len(set(ids.tolist())) == n_nodes[i]


def test_deterministic_and_fixed_shapes():
    """Same seed → identical states; another seed differs; tell compiles once."""
    a, _ = _random_run(3, SMALL, 6)
    b, _ = _random_run(3, SMALL, 6)
    c, _ = _random_run(4, SMALL, 6)
    for sa, sb in zip(a, b, strict=True):
        jax.tree.map(np.testing.assert_array_equal, sa, sb)
    assert not np.array_equal(
        a[-1].population.conn_weight, c[-1].population.conn_weight
    )
    shapes = [jax.tree.map(lambda x: (x.shape, x.dtype), s) for s in a]
    assert all(s == shapes[0] for s in shapes)
    assert _tell._cache_size() >= 1
    before = _tell._cache_size()
    _random_run(5, SMALL, 2)
    assert _tell._cache_size() == before  # no recompilation between generations
    assert isinstance(a[-1], NeatState) and a[-1].key.dtype == jnp.uint32


def test_full_genomes_skip_and_count():
    """With p_add_* = 1 genomes fill up; further mutations are skipped and counted."""
    params = GROW
    states, metrics = _random_run(0, params, 8)
    assert int(metrics["skipped_add_node"]) > 0
    assert int(metrics["skipped_add_connection"]) > 0
    for s in states:
        _assert_valid(s.population, params)
    hidden = np.asarray((states[-1].population.node_kind == KIND_HIDDEN).sum(1))
    assert hidden.max() == params.n_max - params.n_fixed


def test_identical_mutations_share_innovations():
    """One generation from the identical initial topology: innovation ↔ (from id,
    to id) is one-to-one, and a split gene's new node id is the same everywhere."""
    params = GROW
    state = init(jax.random.key(1), params)
    state, metrics = tell(state, jnp.ones(params.pop_size), None, params)
    g = jax.tree.map(np.asarray, state.population)
    by_innov, by_pair, node_of_split = {}, {}, {}
    for i in range(params.pop_size):
        used = g.conn_used[i]
        for c in np.flatnonzero(used):
            pair = (
                int(g.node_id[i, g.conn_src[i, c]]),
                int(g.node_id[i, g.conn_dst[i, c]]),
            )
            by_innov.setdefault(int(g.conn_innov[i, c]), set()).add(pair)
            by_pair.setdefault(pair, set()).add(int(g.conn_innov[i, c]))
        disabled = np.flatnonzero(used & ~g.conn_enabled[i])
        hidden = g.node_id[i, params.n_fixed]
        for c in disabled:  # the split gene of this genome
            node_of_split.setdefault(int(g.conn_innov[i, c]), set()).add(int(hidden))
    assert all(len(v) == 1 for v in by_innov.values())
    assert all(len(v) == 1 for v in by_pair.values())
    assert all(len(v) == 1 for v in node_of_split.values())
    assert int(metrics["added_nodes"]) > len(node_of_split)  # merges did happen
    n_new_nodes = int(metrics["next_node_id"]) - params.n_fixed
    assert n_new_nodes == len(node_of_split)


def test_evolve_callback_and_xor_solves():
    """`evolve` merges aux metrics, stops on the callback; XOR solves (seed 7)."""
    seen = []

    def fitness_fn(pop):
        """XOR fitness plus a `solved` flag merged into the metrics."""
        fitness, solved = xor_fitness(pop, XOR)
        return fitness, {"solved": jnp.any(solved)}

    def callback(metrics):
        """Record the generation; stop once solved."""
        seen.append(metrics["generation"])
        return metrics["solved"]

    result = evolve(fitness_fn, XOR, jax.random.key(7), 80, callback)
    assert seen == list(range(len(seen))) and len(result.history) == len(seen)
    assert result.history[-1]["solved"] and len(seen) < 80
    assert not any(m["solved"] for m in result.history[:-1])
    assert {"species", "threshold", "mean_hidden_nodes", "skipped_add_node"} <= set(
        result.history[-1]
    )


def test_fast_compile_of_init_and_tell_gives_the_same_generations():
    # init and tell are compiled without LLVM's optimisations or XLA's CPU fusion
    # emitters (evolve.FAST_COMPILE): the population and the next generations must
    # be the same bit for bit as with XLA's defaults (at this size; not always at
    # pop 10,000, see evolve.FAST_COMPILE).
    import importlib

    import chex

    module = importlib.import_module("neatq_jax.genome.evolve")
    # XLA's defaults for the options FAST_COMPILE sets (the suite turns them off).
    defaults = {"xla_backend_optimization_level": 2,
                "xla_cpu_use_fusion_emitters": True}
    defaults = {name: defaults[name] for name in module.FAST_COMPILE}
    p = NeatParams(n_inputs=3, n_outputs=2, pop_size=24, n_max=10, c_max=20, s_max=8)
    key = jax.random.key_data(jax.random.key(0))
    born = init.lower(key, p)
    state = born.compile(compiler_options=module.FAST_COMPILE)(key)
    chex.assert_trees_all_equal(state, born.compile(compiler_options=defaults)(key))
    key = jax.random.key_data(jax.random.key(1))
    fit = jnp.linspace(0.0, 3.0, 24, dtype=jnp.float32)
    lowered = _tell.lower(state, fit, key, p)
    fast = lowered.compile(compiler_options=module.FAST_COMPILE)
    full = lowered.compile(compiler_options=defaults)
    for g in range(3):
        fit = jax.random.uniform(jax.random.key(g), (24,)) * 5
        a, _ = fast(state, fit, key)
        b, _ = full(state, fit, key)
        chex.assert_trees_all_equal(a, b)
        state = a


def test_capacity_summary_and_note():
    """Totals and bound generations per padded size; a note only for those bound."""
    records = [{"species_overflow": 3, "skipped_add_node": 0},
               {"species_overflow": 0, "skipped_add_node": 0},
               {"species_overflow": 5, "skipped_add_connection": 2}, {}]
    capacity = capacity_summary(records, SMALL)
    assert capacity == {
        "species_overflow": {"limit": 8, "generations": 2, "count": 8},
        "skipped_add_node": {"limit": 8, "generations": 0, "count": 0},
        "skipped_add_connection": {"limit": 16, "generations": 1, "count": 2}}
    note = capacity_note(capacity)
    assert "neat.s_max = 8 in 2 generations (8 genomes" in note
    assert "neat.c_max = 16 in 1 generation (2 add-connection" in note
    assert "n_max" not in note and "\n" not in note
    assert capacity_note(capacity_summary(records[1:2], SMALL)) is None

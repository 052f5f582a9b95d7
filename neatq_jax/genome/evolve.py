"""Public NEAT API (evosax-like ask/tell on one checkpointable state pytree).

Typical use::

    params = NeatParams(n_inputs=2, n_outputs=1, pop_size=150, n_max=16, c_max=48)
    state = init(jax.random.key(0), params)
    for _ in range(100):
        pop = ask(state)                      # Population, leading axis P
        fitness = my_fitness(pop)             # float [P], >= 0
        state, metrics = tell(state, fitness, None, params)

or `evolve(my_fitness, params, key, generations, callback)`.

`NeatState` holds the population that `ask` returns, the species slot of each of its
genomes, the species records, the innovation record, the speciation threshold, the
generation counter and the PRNG key (raw uint32 key data), so it can be saved and
restored whole (e.g. with orbax). `init` and `tell` are jitted with `params` static;
all shapes are fixed by `params`, so nothing recompiles between generations.

`tell` sanitises the fitness first: NaN, ±inf and negative values become 0 and are
counted in the metrics, so they never reach the species records.

Metrics returned by `tell` (jax scalars), about the evaluated generation:
`generation` (0 = initial population), `best_fitness`, `best_index`,
`mean_fitness`, `species`, `mean_hidden_nodes`, `mean_enabled_connections`,
`best_hidden_nodes`, `best_enabled_connections`, `stagnant_species`, `refocus`,
`nonfinite_fitness`, `negative_fitness`; and about the reproduction step:
`threshold` (after the update), `species_next`, `species_founded`,
`species_overflow` (genomes forced into the closest species: no free slot),
`added_nodes`, `added_connections`, `skipped_add_node`, `skipped_add_connection`
(wanted but the genome had no free slot), `next_innovation`, `next_node_id`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax._xla_options import fast_compile_options
from neatq_jax.genome.innovation import InnovationRecord, init_record
from neatq_jax.genome.layout import (
    Population,
    init_population,
    num_enabled,
    num_hidden,
    take,
)
from neatq_jax.genome.params import NeatParams
from neatq_jax.genome.reproduction import (
    SpeciesState,
    allocate_offspring,
    empty_species,
    make_offspring,
    select_parents,
    species_summary,
    stagnation_and_refocus,
)
from neatq_jax.genome.speciation import GeneSet, speciate


class NeatState(NamedTuple):
    """Whole NEAT state (one pytree)."""

    population: Population  # [P, ...] genomes to evaluate next
    species_of: jax.Array  # int32 [P] species slot of each genome
    species: SpeciesState  # [S] species records
    innovation: InnovationRecord
    threshold: jax.Array  # float32 compatibility threshold
    generation: jax.Array  # int32 number of completed `tell`s
    key: jax.Array  # uint32 [2] raw PRNG key data (threefry)


def _genes(pop: Population) -> GeneSet:
    """Gene sets used by the distance."""
    return GeneSet(pop.conn_innov, pop.conn_weight, pop.conn_used)


def _assign_species(
    species: SpeciesState, pop: Population, alive: jax.Array, threshold: jax.Array,
    params: NeatParams,
) -> tuple[SpeciesState, jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """Speciate `pop` against the live references; reset founded slots.

    Returns (species, species_of [P], founded count, overflow count).
    """
    res = speciate(_genes(pop), species.refs, alive, species.ident, threshold, params)
    count = jax.ops.segment_sum(
        jnp.ones_like(res.species_of), res.species_of, params.s_max
    )
    founded = res.founded
    new_ident = species.next_ident + jnp.cumsum(founded, dtype=jnp.int32) - 1
    species = species._replace(
        alive=count > 0,
        ident=jnp.where(founded, new_ident, species.ident),
        refs=res.refs,
        age=jnp.where(founded, 0, species.age),
        max_hist=jnp.where(founded[:, None], 0.0, species.max_hist),
        next_ident=species.next_ident + jnp.sum(founded, dtype=jnp.int32),
    )
    return species, res.species_of, jnp.sum(founded, dtype=jnp.int32), res.overflow


# NEAT's bookkeeping runs once a generation and takes milliseconds, but its
# programs are large: LLVM's optimisations would triple their compile time, and
# XLA's CPU fusion emitters double it again. Level 0 is also what every result was
# made with: the optimised build is the same bit for bit at small sizes (tested in
# tests/genome) but not always at pop 10,000 (docs/speed.md, "NEAT's tell").
# (_xla_options.fast_compile_options leaves out the emitters' switch where jaxlib
# no longer has it.)
FAST_COMPILE = fast_compile_options()


@partial(jax.jit, static_argnums=1, compiler_options=FAST_COMPILE)
def init(key: jax.Array, params: NeatParams) -> NeatState:
    """Initial state: fully connected population `[P]`, speciated at `threshold`.

    `key` is a typed PRNG key or raw uint32 key data (threefry).
    """
    key = jnp.asarray(jax.random.key_data(key) if _is_typed(key) else key, jnp.uint32)
    k_state, k_pop = jax.random.split(jax.random.wrap_key_data(key))
    # The barrier stops XLA from constant-folding the speciation of the (mostly
    # constant) initial genomes at compile time, which takes seconds.
    # The species records too: with them constant, XLA folds the first-match
    # search over [P, S] at compile time (7 s at P = 10,000).
    pop, species0, alive0, threshold = jax.lax.optimization_barrier((
        init_population(k_pop, params), empty_species(params),
        jnp.zeros(params.s_max, jnp.bool_), jnp.float32(params.threshold)))
    species, species_of, _, _ = _assign_species(
        species0, pop, alive0, threshold, params)
    return NeatState(
        population=pop,
        species_of=species_of,
        species=species,
        innovation=init_record(params.n_initial_connections, params.n_fixed),
        threshold=threshold,
        generation=jnp.int32(0),
        key=jax.random.key_data(k_state),
    )


def ask(state: NeatState) -> Population:
    """The population `[P]` to evaluate."""
    return state.population


def _sanitize(fitness: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Fitness with non-finite and negative values set to 0, plus both counts."""
    fitness = jnp.asarray(fitness, jnp.float32)
    bad = ~jnp.isfinite(fitness)
    neg = fitness < 0
    clean = jnp.where(bad | neg, 0.0, fitness)
    return clean, jnp.sum(bad, dtype=jnp.int32), jnp.sum(neg, dtype=jnp.int32)


@partial(jax.jit, static_argnums=3, compiler_options=FAST_COMPILE)
def _tell(
    state: NeatState, fitness: jax.Array, key: jax.Array, params: NeatParams
) -> tuple[NeatState, dict[str, jax.Array]]:
    """Jitted body of `tell` (`key` is raw uint32 key data)."""
    fitness, n_nonfinite, n_negative = _sanitize(fitness)
    k_sel, k_off = jax.random.split(jax.random.wrap_key_data(key))
    pop = state.population
    count, mean, best = species_summary(fitness, state.species_of, params.s_max)
    species, share, n_stagnant, refocus = stagnation_and_refocus(
        state.species, count, mean, best, params
    )
    n_off = allocate_offspring(share, count, params.pop_size)
    sel = select_parents(k_sel, fitness, state.species_of, count, n_off, params)
    # References for the next speciation: a random member of each species that
    # reproduces; species without offspring die now.
    species = species._replace(
        refs=jax.tree.map(lambda x: x[sel.reference], _genes(pop))
    )
    children, record, stats = make_offspring(
        k_off, pop, fitness, sel, state.innovation, params
    )
    species, species_of, n_founded, overflow = _assign_species(
        species, children, n_off > 0, state.threshold, params
    )
    n_species = jnp.sum(species.alive, dtype=jnp.int32)
    step = jnp.where(
        n_species < params.species_target,
        -params.threshold_step,
        jnp.where(n_species > params.species_target, params.threshold_step, 0.0),
    )
    # As in the listing, the threshold is first adjusted after the second generation.
    threshold = jnp.where(
        state.generation >= 1,
        jnp.maximum(state.threshold + step, params.threshold_min),
        state.threshold,
    ).astype(jnp.float32)
    best_index = jnp.argmax(fitness).astype(jnp.int32)
    metrics = {
        "generation": state.generation,
        "best_fitness": fitness[best_index],
        "best_index": best_index,
        "mean_fitness": jnp.mean(fitness),
        "species": jnp.sum(count > 0, dtype=jnp.int32),
        "species_next": n_species,
        "species_founded": n_founded,
        "species_overflow": overflow,
        "stagnant_species": n_stagnant,
        "refocus": refocus,
        "threshold": threshold,
        "mean_hidden_nodes": jnp.mean(num_hidden(pop).astype(jnp.float32)),
        "mean_enabled_connections": jnp.mean(num_enabled(pop).astype(jnp.float32)),
        "best_hidden_nodes": num_hidden(take(pop, best_index)),
        "best_enabled_connections": num_enabled(take(pop, best_index)),
        "added_nodes": stats.added_nodes,
        "added_connections": stats.added_conns,
        "skipped_add_node": stats.skipped_node_full,
        "skipped_add_connection": stats.skipped_conn_full,
        "nonfinite_fitness": n_nonfinite,
        "negative_fitness": n_negative,
        "next_innovation": record.next_innovation,
        "next_node_id": record.next_node_id,
    }
    new_state = NeatState(
        population=children,
        species_of=species_of,
        species=species,
        innovation=record,
        threshold=threshold,
        generation=state.generation + 1,
        key=state.key,
    )
    return new_state, metrics


def tell(
    state: NeatState, fitness: jax.Array, key: jax.Array | None, params: NeatParams
) -> tuple[NeatState, dict[str, jax.Array]]:
    """Reproduce the population given its fitness `[P]`; returns (state, metrics).

    `key` (typed key or raw uint32 key data) drives this step; None draws from and
    advances the key stored in the state, which makes a run a pure function of the
    initial seed. See the module docstring for the metrics.
    """
    if key is None:
        stored, key = _split_stored(state.key)
        state = state._replace(key=stored)
    if _is_typed(key):
        key = jax.random.key_data(key)
    return _tell(state, fitness, key, params)


@partial(jax.jit, compiler_options=FAST_COMPILE)
def _split_stored(key_data: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The stored key data ``[2]`` split into the next stored key and this step's
    key, both as key data (one program, where op by op took four)."""
    stored, key = jax.random.split(jax.random.wrap_key_data(key_data))
    return jax.random.key_data(stored), jax.random.key_data(key)


def _is_typed(key: jax.Array) -> bool:
    """True for a new-style typed PRNG key array."""
    return jnp.issubdtype(key.dtype, jax.dtypes.prng_key)


def species_sizes(state: NeatState) -> tuple[list[int], list[int]]:
    """Global ids and member counts of the species of ``state``'s population,
    as host lists (for reports)."""
    of = np.asarray(state.species_of)
    ident = np.asarray(state.species.ident)
    counts = np.bincount(of, minlength=ident.shape[0])
    live = np.flatnonzero(counts)
    return ident[live].tolist(), counts[live].tolist()


# Where the fixed-size padding changes NEAT (a listing without bounds would not):
# each metric of `tell` that counts it, and the NeatParams size that bounds it.
CAPACITY_LIMITS = {"species_overflow": "s_max", "skipped_add_node": "n_max",
                   "skipped_add_connection": "c_max"}


def capacity_summary(records: Iterable[dict[str, Any]], params: NeatParams
                     ) -> dict[str, dict[str, int]]:
    """How often the padded sizes bound a run, from its per-generation metrics.

    For each metric of :data:`CAPACITY_LIMITS`: the size (``limit``), the
    generations in which it bound (``generations``) and the total ``count``
    (genomes forced into the closest species, or structural mutations skipped).
    Records without the metric (a solving generation, older runs) count as 0.
    """
    out = {}
    for metric, size in CAPACITY_LIMITS.items():
        counts = [int(r.get(metric) or 0) for r in records]
        out[metric] = {"limit": int(getattr(params, size)),
                       "generations": sum(c > 0 for c in counts), "count": sum(counts)}
    return out


def capacity_note(capacity: dict[str, dict[str, int]]) -> str | None:
    """One line naming each padded size that bound a run (see
    :func:`capacity_summary`), or None when none did."""
    effect = {"species_overflow": "genomes joined the closest species instead of "
                                  "founding one",
              "skipped_add_node": "add-node mutations skipped",
              "skipped_add_connection": "add-connection mutations skipped"}
    parts = [f"neat.{CAPACITY_LIMITS[m]} = {c['limit']} in {c['generations']} "
             f"generation{'s' * (c['generations'] != 1)} ({c['count']} {effect[m]})"
             for m, c in capacity.items() if c["count"]]
    if not parts:
        return None
    return ("note: the padded sizes bound this run (larger ones would give another "
            "run): " + "; ".join(parts))


class EvolveResult(NamedTuple):
    """Outcome of `evolve`."""

    state: NeatState  # state after the last `tell`
    best_genome: Population  # best genome seen (single genome, no P axis)
    best_fitness: float
    history: list[dict[str, Any]]  # per-generation metrics as Python numbers


def evolve(
    fitness_fn: Callable[[Population], Any],
    params: NeatParams,
    key: jax.Array,
    generations: int,
    callback: Callable[[dict[str, Any]], bool | None] | None = None,
) -> EvolveResult:
    """Run NEAT for up to `generations` against a jittable `fitness_fn`.

    `fitness_fn(pop)` returns fitness `[P]` (>= 0), or `(fitness, aux)` with `aux` a
    dict of scalars that is merged into the metrics (e.g. `{"solved": ...}`).
    `callback(metrics)` runs after every generation with the metrics as Python
    numbers; returning True stops the run.
    """
    fit = jax.jit(fitness_fn)
    state = init(key, params)
    best_genome, best_fitness, history = take(state.population, 0), -np.inf, []
    for _ in range(generations):
        pop = ask(state)
        out = fit(pop)
        fitness, aux = out if isinstance(out, tuple) else (out, {})
        state, metrics = tell(state, fitness, None, params)
        metrics = {k: v.item() for k, v in jax.device_get({**metrics, **aux}).items()}
        history.append(metrics)
        if metrics["best_fitness"] > best_fitness:
            best_fitness = metrics["best_fitness"]
            best_genome = take(pop, metrics["best_index"])
        if callback is not None and callback(metrics):
            break
    return EvolveResult(state, best_genome, float(best_fitness), history)

"""Experiment ``xor``: NEAT on XOR, the classic sanity check of a NEAT (issue 3).

Networks get the two XOR inputs plus the bias node and have one sigmoid output.
Fitness is (4 − Σ|error|)² over the four patterns; a network solves XOR when all
four outputs are on the right side of 0.5. Generations are counted from 1 (the
initial population), so ``evaluations = generation_solved × pop_size``: a whole
generation is evaluated at once.

Run directory: ``metrics.jsonl`` has one line per generation (fitness, species,
threshold, mean hidden nodes and enabled connections, skipped mutations, ...),
``summary.json`` the result, ``solution.json`` the solving (or best) genome.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax.experiments import checkpoint_section, top_fields
from neatq_jax.genome.params import field_docs
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir

XOR_INPUTS = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], np.float32)
XOR_TARGETS = np.array([0, 1, 1, 0], np.float32)
FIXED_SIZES = ("n_inputs", "n_outputs")  # set by the task, not the config


def neat_section(defaults: G.NeatParams) -> dict[str, C.Field]:
    """A ``[neat]`` config section with one field per `NeatParams` field."""
    docs = field_docs()
    fields: dict[str, C.Field] = {}
    for name, doc in docs.items():
        if name in FIXED_SIZES:
            continue
        value = getattr(defaults, name)
        if isinstance(value, int):
            fields[name] = C.integer(value, doc, lo=0)
        elif name.startswith("p_"):
            fields[name] = C.probability(value, doc)
        else:
            fields[name] = C.real(value, doc, lo=0.0)
    return fields


def neat_params(section: dict[str, Any], n_inputs: int, n_outputs: int) -> G.NeatParams:
    """`NeatParams` from a resolved ``[neat]`` section; bad values → ConfigError."""
    try:
        return G.NeatParams(n_inputs=n_inputs, n_outputs=n_outputs, **section)
    except ValueError as err:
        raise C.ConfigError(f"neat: {err}") from None


XOR_DEFAULTS = G.NeatParams(n_inputs=2, n_outputs=1, pop_size=150, n_max=24, c_max=64)

SCHEMA = {
    C.TOP: top_fields("xor"),
    "neat": neat_section(XOR_DEFAULTS),
    "xor": {
        "generations": C.integer(500, "maximum number of generations", lo=1),
    },
    "checkpoint": checkpoint_section(),
}


def validate(cfg: C.Config) -> None:
    """Cross-field checks of the ``[neat]`` sizes and probabilities."""
    params(cfg)


def params(cfg: C.Config) -> G.NeatParams:
    """The NEAT parameters of a resolved config."""
    return neat_params(cfg["neat"], n_inputs=2, n_outputs=1)


def xor_outputs(pop: G.Population, params: G.NeatParams) -> jax.Array:
    """Network output `[P, 4]` for the four XOR patterns."""
    x = jnp.asarray(XOR_INPUTS)

    def one(genome: G.Genome) -> jax.Array:
        """Outputs of one genome on all patterns."""
        return jax.vmap(lambda v: G.forward(genome, v, params)[0])(x)

    return jax.vmap(one)(pop)


def xor_fitness(pop: G.Population, params: G.NeatParams) -> tuple[jax.Array, jax.Array]:
    """Fitness (4 − Σ|error|)² `[P]` and whether each genome solves XOR `[P]`."""
    out = xor_outputs(pop, params)
    target = jnp.asarray(XOR_TARGETS)[None, :]
    fitness = (4.0 - jnp.sum(jnp.abs(out - target), axis=-1)) ** 2
    solved = jnp.all(jnp.where(target > 0.5, out > 0.5, out < 0.5), axis=-1)
    return fitness, solved


def genome_to_json(genome: G.Genome) -> dict[str, Any]:
    """A single genome as plain lists (active nodes and used genes only)."""
    g = jax.tree.map(np.asarray, genome)
    nodes = np.flatnonzero(g.node_active)
    genes = np.flatnonzero(g.conn_used)
    return {
        "nodes": [
            {"id": int(g.node_id[s]), "kind": int(g.node_kind[s])} for s in nodes
        ],
        "genes": [
            {
                "innovation": int(g.conn_innov[c]),
                "from": int(g.node_id[g.conn_src[c]]),
                "to": int(g.node_id[g.conn_dst[c]]),
                "weight": float(g.conn_weight[c]),
                "enabled": bool(g.conn_enabled[c]),
            }
            for c in genes
        ],
    }


def genome_from_json(data: dict[str, Any], params: G.NeatParams) -> G.Genome:
    """Inverse of `genome_to_json`."""
    hidden = [n["id"] for n in data["nodes"] if n["kind"] == G.KIND_HIDDEN]
    genes = [
        (g["innovation"], g["from"], g["to"], g["weight"], g["enabled"])
        for g in data["genes"]
    ]
    return G.make_genome(params, hidden, genes)


def _generation_record(gen: int, metrics: dict[str, Any], n_solved: int) -> dict:
    """One metrics.jsonl line (generation counted from 1)."""
    keep = (
        "best_fitness", "mean_fitness", "species", "threshold", "mean_hidden_nodes",
        "mean_enabled_connections", "skipped_add_node", "skipped_add_connection",
        "added_nodes", "added_connections", "species_founded", "stagnant_species",
        "refocus", "nonfinite_fitness",
    )  # fmt: skip
    return {
        "generation": gen,
        **{k: metrics[k] for k in keep},
        "solved_count": n_solved,
    }


def train(cfg: C.Config, run: RunDir, progress: Progress) -> dict[str, Any]:
    """Evolve until solved or out of generations; write the run directory.

    ``wall_time_s`` is the evolution after compilation (``compile_time_s``).
    """
    p = params(cfg)
    generations = cfg["xor"]["generations"]
    fitness_fn = jax.jit(lambda pop: xor_fitness(pop, p))
    start = time.perf_counter()
    state = G.init(jax.random.key(cfg["seed"]), p)
    # Compile once up front (tell is pure, the result is discarded) so that
    # wall_time_s measures evolution only.
    jax.block_until_ready(G.tell(state, fitness_fn(G.ask(state))[0], None, p))
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    solution = None  # (fitness, genome) of the solving network
    best = (-1.0, G.take(G.ask(state), 0))  # best network seen, if none solves
    progress.start(generations, "generations")
    gen = 0
    for gen in range(1, generations + 1):
        pop = G.ask(state)
        fitness, solved = fitness_fn(pop)
        state, metrics = G.tell(state, fitness, None, p)
        metrics = {k: v.item() for k, v in jax.device_get(metrics).items()}
        solved = np.asarray(solved)
        run.append_metrics(
            {
                **_generation_record(gen, metrics, int(solved.sum())),
                "wall_time_s": time.perf_counter() - start,
            }
        )
        if metrics["best_fitness"] > best[0]:
            best = (metrics["best_fitness"], G.take(pop, metrics["best_index"]))
        progress.update(
            gen,
            f"best {metrics['best_fitness']:6.3f}  species {metrics['species']:3d}",
        )
        if solved.any():
            f = np.where(solved, np.asarray(fitness), -np.inf)
            solution = (float(f.max()), G.take(pop, int(np.argmax(f))))
            break
    wall_s = time.perf_counter() - start
    progress.finish()
    fitness, genome = solution if solution is not None else best
    outputs = np.asarray(jax.jit(xor_outputs, static_argnums=1)(G.stack([genome]), p))
    summary = {
        "task": "xor",
        "solved": solution is not None,
        "generation_solved": gen if solution is not None else None,
        "generations_run": gen,
        "pop_size": p.pop_size,
        "evaluations": gen * p.pop_size,
        "hidden_nodes": int(G.num_hidden(genome)),
        "enabled_connections": int(G.num_enabled(genome)),
        "fitness": fitness,
        "outputs": [float(o) for o in outputs[0]],
        "wall_time_s": wall_s,
        "compile_time_s": compile_s,
        "wall_time_fields": ["wall_time_s", "compile_time_s"],
    }
    run.write_json("solution.json", genome_to_json(genome))
    run.write_json("summary.json", summary)
    return summary


def evaluate(run: RunDir) -> dict[str, Any]:
    """Re-evaluate a finished run's saved genome on the four patterns."""
    import json

    from neatq_jax.experiments import load

    cfg, _ = load(run.file("config.toml"))
    p = params(cfg)
    try:
        data = json.loads(run.file("solution.json").read_text())
    except OSError:
        raise C.ConfigError(
            f"{run.path}: no solution.json; did the run finish?"
        ) from None
    pop = G.stack([genome_from_json(data, p)])
    fitness, solved = jax.device_get(xor_fitness(pop, p))
    return {
        "task": "xor",
        "solved": bool(solved[0]),
        "fitness": float(fitness[0]),
        "outputs": [float(o) for o in np.asarray(xor_outputs(pop, p))[0]],
    }

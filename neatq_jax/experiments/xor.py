"""Experiment ``xor``: NEAT on XOR, the classic sanity check of a NEAT (issue 3).

Networks get the two XOR inputs plus the bias node and have one sigmoid output.
Fitness is (4 − Σ|error|)² over the four patterns; a network solves XOR when all
four outputs are on the right side of 0.5. Generations are counted from 1 (the
initial population), so ``evaluations = generation_solved × pop_size``: a whole
generation is evaluated at once.

Run directory: ``metrics.jsonl`` has one line per generation (fitness, species,
threshold, mean hidden nodes and enabled connections, skipped mutations, ...),
``summary.json`` the result, ``solution.json`` the solving (or best) genome.

The trainer state (:func:`initial_state`: the NeatState, the best network so far
and the solution) is checkpointed after every ``checkpoint.every`` generations;
``neatq train --resume`` continues from the latest one and ends bit-identical to
an uninterrupted run except :data:`WALL_TIME_FIELDS`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import resources, training
from neatq_jax.experiments.sections import (
    checkpoint_section,
    neat_params,
    neat_section,
    top_fields,
)
from neatq_jax.genome.io import genome_to_json, node_names
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir

XOR_INPUTS = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], np.float32)
XOR_TARGETS = np.array([0, 1, 1, 0], np.float32)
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
    """Cross-field checks of the ``[neat]`` sizes and probabilities, and sizes
    that fit the machine."""
    resources.bounded("xor.generations", cfg["xor"]["generations"],
                      resources.MAX_GENERATIONS, "the number of generations")
    resources.check_xor(params(cfg))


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


def _generation_record(gen: int, metrics: dict[str, Any], n_solved: int) -> dict:
    """One metrics.jsonl line (generation counted from 1)."""
    keep = (
        "best_fitness", "mean_fitness", "species", "threshold", "mean_hidden_nodes",
        "mean_enabled_connections", "skipped_add_node", "skipped_add_connection",
        "added_nodes", "added_connections", "species_founded", "species_overflow",
        "stagnant_species", "refocus", "nonfinite_fitness",
    )  # fmt: skip
    return {
        "generation": gen,
        **{k: metrics[k] for k in keep},
        "solved_count": n_solved,
    }


# Module-level jits with the (hashable) params static: repeated runs in one
# process (tests, notebooks, resumes) reuse the compiled programs.
_fitness = jax.jit(xor_fitness, static_argnums=1)
_outputs = jax.jit(xor_outputs, static_argnums=1)

# Fields of summary.json and of each metrics.jsonl line that measure time; all
# others are bit-identical between a resumed and an uninterrupted run.
WALL_TIME_FIELDS = ("wall_time_s", "compile_time_s")


def _genome(pop: G.Population, index: int) -> G.Genome:
    """Genome ``index`` of ``pop`` as numpy arrays (host memory, checkpointable)."""
    return jax.device_get(G.take(pop, index))


class XorProgram(training.SolvingGenerations):
    """NEAT on XOR as a :class:`~neatq_jax.training.Program`: a step is a
    generation; ``tell`` draws from the key in the NeatState, so a resumed run
    equals an uninterrupted one except :data:`WALL_TIME_FIELDS`."""

    wall_time_fields = WALL_TIME_FIELDS

    def __init__(self, cfg: C.Config, run: RunDir, progress: Progress | None = None):
        self.cfg, self.run, self.p = cfg, run, params(cfg)
        self.total = cfg["xor"]["generations"]

    def initial_state(self) -> dict[str, Any]:
        """Before generation 1: ``neat`` the whole NeatState; ``best`` the best
        network so far (``fitness`` float64 [], −1 before generation 1, and its
        ``genome``); ``solution`` the solving network (``generation`` int64 [], 0
        until one solves, then its ``fitness`` and ``genome``). Fixed shapes.

        Compiles ``tell`` and the fitness once (the result is discarded), so the
        per-generation times measure evolution only.
        """
        neat = G.init(jax.random.key(self.cfg["seed"]), self.p)
        jax.block_until_ready(G.tell(neat, _fitness(G.ask(neat), self.p)[0], None,
                                     self.p))
        first = _genome(G.ask(neat), 0)
        return {
            "neat": neat,
            "best": {"fitness": np.asarray(-1.0, np.float64), "genome": first},
            "solution": {
                "generation": np.zeros((), np.int64),
                "fitness": np.zeros((), np.float64),
                "genome": jax.tree.map(np.zeros_like, first),
            },
        }

    def note(self, record: dict[str, Any]) -> str:
        """Best fitness and species."""
        return f"best {record['best_fitness']:6.3f}  species {record['species']:3d}"

    def run_step(self, state: dict[str, Any], gen: int
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Generation ``gen``: evaluate, record, reproduce."""
        pop = G.ask(state["neat"])
        fitness, solved = _fitness(pop, self.p)
        ids, sizes = G.species_sizes(state["neat"])
        neat, metrics = G.tell(state["neat"], fitness, None, self.p)
        metrics = {k: v.item() for k, v in jax.device_get(metrics).items()}
        solved = np.asarray(solved)
        best, solution = state["best"], state["solution"]
        if metrics["best_fitness"] > float(best["fitness"]):
            best = {"fitness": np.asarray(metrics["best_fitness"], np.float64),
                    "genome": _genome(pop, metrics["best_index"])}
        if solved.any():
            f = np.where(solved, np.asarray(fitness), -np.inf)
            solution = {"generation": np.asarray(gen, np.int64),
                        "fitness": np.asarray(float(f.max()), np.float64),
                        "genome": _genome(pop, int(np.argmax(f)))}
        record = {**_generation_record(gen, metrics, int(solved.sum())),
                  "species_ids": ids, "species_sizes": sizes}
        return {"neat": neat, "best": best, "solution": solution}, record

    def finish(self, state: dict[str, Any], steps: int, timing: dict[str, float]
               ) -> dict[str, Any]:
        """``solution.json`` (the solving or best network) and the summary."""
        solved = self.done(state)
        record = state["solution"] if solved else state["best"]
        fitness, genome = float(record["fitness"]), record["genome"]
        outputs = np.asarray(_outputs(G.stack([genome]), self.p))
        names = node_names(self.p, ("x1", "x2"), ("xor",))
        self.run.write_json("solution.json", {
            "format": 1, "task": "xor", "kind": "solution" if solved else "best",
            "solved": solved, "generation": int(state["solution"]["generation"])
            if solved else None, "fitness": fitness, "inputs": ["x1", "x2"],
            "actions": ["xor"], **genome_to_json(genome, names)})
        return {
            "task": "xor",
            "solved": solved,
            "generation_solved": steps if solved else None,
            "generations_run": steps,
            "pop_size": self.p.pop_size,
            "evaluations": steps * self.p.pop_size,
            "hidden_nodes": int(G.num_hidden(genome)),
            "enabled_connections": int(G.num_enabled(genome)),
            "fitness": fitness,
            "outputs": [float(o) for o in outputs[0]],
            "capacity": G.capacity_summary(self.run.metrics_records(), self.p),
        }


def program(cfg: C.Config, run: RunDir, progress: Progress | None = None
            ) -> XorProgram:
    """The training program of a validated config."""
    return XorProgram(cfg, run, progress)


def evaluate(run: RunDir, cfg: C.Config, perturb: int, scale: float = 1.0
             ) -> dict[str, Any]:
    """Re-evaluate a finished run's saved genome on the four patterns."""
    from neatq_jax.experiments.artefacts import genome_of, read_network

    del perturb, scale
    p = params(cfg)
    pop = G.stack([genome_of(read_network(run), p, run)])
    fitness, solved = jax.device_get(_fitness(pop, p))
    return {
        "task": "xor",
        "solved": bool(solved[0]),
        "fitness": float(fitness[0]),
        "outputs": [float(o) for o in np.asarray(_outputs(pop, p))[0]],
    }

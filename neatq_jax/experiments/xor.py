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

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax.checkpoint import Checkpointer, GracefulStop, Interrupted, Session
from neatq_jax.experiments import (
    checkpoint_section,
    neat_params,
    neat_section,
    top_fields,
)
from neatq_jax.genome.io import genome_from_json, genome_to_json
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


# Module-level jits with the (hashable) params static: repeated runs in one
# process (tests, notebooks, resumes) reuse the compiled programs.
_fitness = jax.jit(xor_fitness, static_argnums=1)
_outputs = jax.jit(xor_outputs, static_argnums=1)

RESUMABLE = True  # train() takes resume=/force= (``neatq train --resume``)

# Fields of summary.json and of each metrics.jsonl line that measure time; all
# others are bit-identical between a resumed and an uninterrupted run.
WALL_TIME_FIELDS = ("wall_time_s", "compile_time_s")


def _genome(pop: G.Population, index: int) -> G.Genome:
    """Genome ``index`` of ``pop`` as numpy arrays (host memory, checkpointable)."""
    return jax.device_get(G.take(pop, index))


def initial_state(cfg: C.Config) -> dict[str, Any]:
    """The trainer state before generation 1: the checkpointed pytree.

    ``neat`` is the whole :class:`~neatq_jax.genome.NeatState` (its key data
    drives every ``tell``); ``best`` the best network seen so far (``fitness``
    float64 [], −1 before generation 1, and its ``genome``, numpy); ``solution``
    the solving network (``generation`` int64 [], 0 until one solves, then its
    ``fitness`` and ``genome``). Fixed shapes, so one restore template fits every
    checkpoint of a run.
    """
    neat = G.init(jax.random.key(cfg["seed"]), params(cfg))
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


def train(
    cfg: C.Config,
    run: RunDir,
    progress: Progress,
    *,
    resume: bool = False,
    force: bool = False,
) -> dict[str, Any]:
    """Evolve until solved or out of generations; write the run directory.

    ``wall_time_s`` is the evolution after compilation (``compile_time_s``),
    over all sessions of a resumed run. Checkpoints go to ``run/checkpoints``
    after every ``checkpoint.every`` generations (step = generations done; step
    0 is the initial state) and after the last one (the solving one, if any).
    With ``resume`` the latest good checkpoint is restored and evolution goes on
    with the next generation; ``tell`` draws from the key in the NeatState, so
    the result equals an uninterrupted run's except :data:`WALL_TIME_FIELDS`.
    ``force`` accepts a config that differs from the checkpoint's.
    """
    p = params(cfg)
    generations = cfg["xor"]["generations"]
    t0 = time.perf_counter()
    state = initial_state(cfg)
    # Compile once up front (tell is pure, the result is discarded) so that
    # wall_time_s measures evolution only.
    neat = state["neat"]
    jax.block_until_ready(G.tell(neat, _fitness(G.ask(neat), p)[0], None, p))
    compile_s = time.perf_counter() - t0
    with Checkpointer(run, cfg) as ckpt, GracefulStop() as stop:
        session = Session.for_generations(
            ckpt, stop, run, lambda: state["solution"]["generation"],
            compile_s=compile_s
        )
        gen, state = session.begin_generations(
            state, generations, resume=resume, force=force, progress=progress
        )

        def stop_here() -> Interrupted:
            """Save the last complete generation and build the stop to raise."""
            return session.stop_after_generation(gen, state, generations)

        progress.start(generations, "generations")
        while gen < generations and not int(state["solution"]["generation"]):
            if stop.requested:  # arrived before the first generation
                raise stop_here()
            gen += 1
            pop = G.ask(state["neat"])
            fitness, solved = _fitness(pop, p)
            neat, metrics = G.tell(state["neat"], fitness, None, p)
            metrics = {k: v.item() for k, v in jax.device_get(metrics).items()}
            solved = np.asarray(solved)
            best, solution = state["best"], state["solution"]
            if metrics["best_fitness"] > float(best["fitness"]):
                best = {
                    "fitness": np.asarray(metrics["best_fitness"], np.float64),
                    "genome": _genome(pop, metrics["best_index"]),
                }
            if solved.any():
                f = np.where(solved, np.asarray(fitness), -np.inf)
                solution = {
                    "generation": np.asarray(gen, np.int64),
                    "fitness": np.asarray(float(f.max()), np.float64),
                    "genome": _genome(pop, int(np.argmax(f))),
                }
            state = {"neat": neat, "best": best, "solution": solution}
            run.append_metrics(  # before the save: it records the length
                {
                    **_generation_record(gen, metrics, int(solved.sum())),
                    "wall_time_s": session.wall(),
                }
            )
            if stop.requested:
                raise stop_here()
            # A solving generation ends the run: always save it (the record).
            session.save(gen, state, force=bool(solved.any()))
            progress.update(
                gen,
                f"best {metrics['best_fitness']:6.3f}  species {metrics['species']:3d}",
            )
        session.save(gen, state, force=True)
    wall_s, compile_s = session.wall(), session.compile_time()
    progress.finish()
    solved = bool(state["solution"]["generation"])
    record = state["solution"] if solved else state["best"]
    fitness, genome = float(record["fitness"]), record["genome"]
    outputs = np.asarray(_outputs(G.stack([genome]), p))
    summary = {
        "task": "xor",
        "solved": solved,
        "generation_solved": gen if solved else None,
        "generations_run": gen,
        "pop_size": p.pop_size,
        "evaluations": gen * p.pop_size,
        "hidden_nodes": int(G.num_hidden(genome)),
        "enabled_connections": int(G.num_enabled(genome)),
        "fitness": fitness,
        "outputs": [float(o) for o in outputs[0]],
        "wall_time_s": wall_s,
        "compile_time_s": compile_s,
        # Apply to summary.json and to every metrics.jsonl line.
        "wall_time_fields": list(WALL_TIME_FIELDS),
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

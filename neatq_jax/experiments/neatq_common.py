"""The NEAT+Q generation loop shared by the pendulum and walker experiments.

Each generation is one compiled :func:`neatq_jax.neatq.run_groups` call (all
episodes, all lanes, TD learning included; the selection groups split over the
devices), merged on one device; then the learned weights are written back
(Lamarckian) and NEAT reproduces. ``metrics.jsonl`` gets one line per
generation; the solving episode's network goes to ``solution.json``.

The trainer state (:func:`initial_state`: the whole NEAT state, the run totals
and the solution record) is checkpointed after every ``checkpoint.every``
generations; ``neatq train --resume`` continues from the latest one and ends
bit-identical to an uninterrupted run except :data:`WALL_TIME_FIELDS`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.checkpoint import Checkpointer, GracefulStop, Interrupted, Session
from neatq_jax.devices import call_placed
from neatq_jax.experiments import neat_params
from neatq_jax.genome.io import genome_from_json, genome_to_json
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir

QP = NQ.QParams()


def neatq_section(episodes_per_individual: int, lanes: int) -> dict[str, C.Field]:
    """The ``[neatq]`` section: TD learning, episode selection, run length."""
    return {
        "generations": C.integer(50, "maximum number of generations", lo=1),
        "episodes_per_individual": C.integer(
            episodes_per_individual, "episode budget per generation / P", lo=1
        ),
        "selection": C.choice(QP.selection, NQ.SELECTIONS, "which individual plays"),
        "lanes": C.integer(
            lanes, "concurrent episodes for IE, all groups (0: one per individual)",
            lo=0,
        ),
        "groups": C.integer(
            QP.groups,
            "selection groups: each plays its share of the population on its share "
            "of the lanes, in parallel over devices",
            lo=1,
        ),
        "ie_z": C.positive(QP.ie_z, "IE confidence multiplier z"),
        "epsilon": C.probability(QP.epsilon, "exploration probability"),
        "gamma": C.probability(QP.gamma, "discount factor"),
        "output_scale": C.positive(QP.output_scale, "c: Q = c · network outputs"),
        "learning_rate": C.positive(QP.learning_rate, "N of the backprop rule"),
        "alpha0": C.probability(QP.alpha0, "initial per-individual TD step α"),
        "anneal_episodes": C.integer(
            QP.anneal_episodes, "α reaches 0 after this many episodes", lo=1
        ),
        "td_update": C.choice(QP.td_update, NQ.TD_UPDATES, "TD update rule"),
        "autodiff_iters": C.integer(
            QP.autodiff_iters, "unrolled relaxation steps for autodiff", lo=1
        ),
        "lamarckian": C.boolean(QP.lamarckian, "write learned weights into genomes"),
    }


def quirks_section() -> dict[str, C.Field]:
    """The listing's NEAT+Q quirks (SPEC §4), all off by default."""
    return {
        "credit_greedy_action": C.boolean(
            False, "listing: credit the greedy action even after exploring"
        ),
        "no_terminal_update": C.boolean(False, "listing: no update on terminal steps"),
        "ie_seed_formula": C.boolean(
            False, "listing: IE ranks last return + z·std(e)/√e_i"
        ),
        "fitness_last_episode": C.boolean(
            False, "listing: fitness is the last episode's return"
        ),
    }


def q_params(cfg: C.Config) -> NQ.QParams:
    """Static NEAT+Q parameters from the ``[neatq]`` and ``[quirks]`` sections."""
    section = {k: v for k, v in cfg["neatq"].items() if k != "generations"}
    return NQ.QParams(**section, **cfg["quirks"])


def validate_groups(cfg: C.Config) -> None:
    """Refuse selection groups that do not split the population and lanes evenly."""
    try:
        q_params(cfg).check_groups(cfg["neat"]["pop_size"])
    except ValueError as err:
        raise C.ConfigError(f"neatq.groups: {err}") from None


def _record(
    gen: int,
    res: NQ.GenerationResult,
    metrics: dict[str, Any],
    seconds: float,
    total_s: float,
) -> dict[str, Any]:
    """One ``metrics.jsonl`` line (generation counted from 1)."""
    env_steps = int(res.env_steps)
    record = {
        "generation": gen,
        "best_fitness": float(np.max(res.fitness)),
        "mean_fitness": float(np.mean(res.fitness)),
        "episodes": int(res.episodes_done),
        "env_steps": env_steps,
        "lane_utilisation": env_steps / max(int(res.lane_steps), 1),
        "nan_episodes": int(res.nan_episodes),
        "solved": bool(res.solved),
    }
    for key in (
        "species",
        "threshold",
        "mean_hidden_nodes",
        "mean_enabled_connections",
        "skipped_add_node",
        "skipped_add_connection",
        "nonfinite_fitness",
    ):
        if key in metrics:
            record[key] = metrics[key]
    record["env_steps_per_s"] = env_steps / max(seconds, 1e-9)
    record["wall_time_s"] = total_s
    return record


class Scoring(NamedTuple):
    """How an experiment reads an episode's ``task.trace`` rows ``[T, F]``."""

    fields: tuple[str, ...]  # column names of a trace row
    dt: float  # seconds per step
    score: Callable[[np.ndarray], dict[str, Any]]  # thesis metrics of a trace


def write_trace(run: RunDir, name: str, rows: np.ndarray, scoring: Scoring) -> None:
    """Write trace rows ``[T, F]`` as CSV with a leading time column."""
    t = scoring.dt * np.arange(1, rows.shape[0] + 1)
    body = ((f"{t[i]:.6g}", *(f"{v:.6g}" for v in rows[i])) for i in range(t.size))
    run.write_csv(name, ("t", *scoring.fields), body)


# Frozen ε-greedy episodes replayed per solution: how much of its success is
# exploration luck (summary "exploring"); 100 give the rate to about ±5 %.
EXPLORING_EPISODES = 100

# One program for the greedy rollout and the exploring replays (vmapped).
_rollouts = jax.jit(
    jax.vmap(NQ.policy_rollout, (None, None, None, None, 0, 0)), static_argnums=(2, 3)
)


def evaluate_solution(
    genome: G.Genome,
    task: NQ.Task,
    neat: G.NeatParams,
    scoring: Scoring,
    run: RunDir,
    epsilon: float,
    key: jax.Array,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A solution's frozen network (no learning), run from the task's start.

    Returns the greedy rollout's metrics (its trace goes to ``trajectory.csv``)
    and, over :data:`EXPLORING_EPISODES` ε-greedy episodes with noise from
    ``key``, the success rate and mean return: whether the network solves the
    task by itself, or only with a lucky draw of exploration.
    """
    n = EXPLORING_EPISODES
    keys = jax.random.split(key, n + 1)
    eps = jnp.full((n + 1,), epsilon, jnp.float32).at[0].set(0.0)
    rows, rewards, live = jax.device_get(
        _rollouts(G.dense_weights(genome), genome, task, neat, keys, eps)
    )
    greedy_rows = rows[0][live[0]]
    write_trace(run, "trajectory.csv", greedy_rows, scoring)
    greedy = {
        **scoring.score(greedy_rows),
        "return": float(np.sum(rewards[0])),
        "env_steps": int(live[0].sum()),
    }
    successes = [scoring.score(rows[i][live[i]])["success"] for i in range(1, n + 1)]
    exploring = {
        "episodes": n,
        "epsilon": float(epsilon),
        "success_rate": float(np.mean(successes)),
        "mean_return": float(np.mean(np.sum(rewards[1:], axis=-1))),
    }
    return greedy, exploring


def evaluate_run(
    run: RunDir,
    make_task: Callable[[C.Config], NQ.Task],
    neat_of: Callable[[C.Config], G.NeatParams],
    scoring_of: Callable[[NQ.Task], Scoring],
) -> dict[str, Any]:
    """``neatq evaluate``: re-run the greedy rollout of a run's ``solution.json``."""
    from neatq_jax.experiments import load

    cfg, _ = load(run.file("config.toml"))
    try:
        data = json.loads(run.file("solution.json").read_text())
    except OSError:
        raise C.ConfigError(
            f"{run.path}: no solution.json (the run did not solve)"
        ) from None
    neat, task = neat_of(cfg), make_task(cfg)
    genome = genome_from_json(data, neat)
    greedy, exploring = evaluate_solution(
        genome, task, neat, scoring_of(task), run, q_params(cfg).epsilon,
        exploring_key(cfg),
    )
    return {"task": cfg["task"], "greedy": greedy, "exploring": exploring}


def exploring_key(cfg: C.Config) -> jax.Array:
    """The fixed noise key of a run's exploring replays (from its seed)."""
    return jax.random.fold_in(jax.random.key(cfg["seed"]), 0x5EED)


# Module-level jits with the (hashable) params static: repeated runs in one
# process (tests, notebooks, resumes) reuse the compiled programs.
_run_groups = jax.jit(NQ.run_groups, static_argnums=(2, 3, 4, 5))
# Merged on one device, apart from the groups' program: merged inside it, a group
# that finished early would wait in a cross-device collective for the others.
_merge_groups = jax.jit(NQ.merge_groups)
_inherit = jax.jit(NQ.inherit, static_argnums=2)

# Fields of summary.json and of each metrics.jsonl line that measure time; all
# others are bit-identical between a resumed and an uninterrupted run.
WALL_TIME_FIELDS = ("wall_time_s", "compile_time_s", "env_steps_per_s")

_TOTALS = ("env_steps", "episodes", "lane_steps", "nan_episodes")


def no_solution(population: G.Population, out: NQ.GenerationResult) -> dict[str, Any]:
    """The solution record of a run that has not solved: zeros, fixed shapes.

    ``out`` gives the trace's shape and dtypes (a result or its ``out_info``).
    The record always has these shapes, so one restore template fits every
    checkpoint of a run; ``generation`` 0 means "no solution".
    """
    genome = jax.tree.map(lambda x: np.zeros(x.shape[1:], x.dtype), population)
    return {
        "generation": np.zeros((), np.int64),
        "genome": genome,
        "trace": np.zeros(out.solved_trace.shape, out.solved_trace.dtype),
        "length": np.zeros((), np.int64),
        "return": np.zeros((), out.solved_return.dtype),
    }


def _add_totals(totals: dict[str, Any], res: NQ.GenerationResult) -> dict[str, Any]:
    """The run totals after generation result ``res``, as int64 numpy scalars."""
    counts = {
        "env_steps": res.env_steps,
        "episodes": res.episodes_done,
        "lane_steps": res.lane_steps,
        "nan_episodes": res.nan_episodes,
    }
    return {k: np.asarray(int(totals[k]) + int(counts[k]), np.int64) for k in _TOTALS}


def initial_state(neat_state: G.NeatState, out: NQ.GenerationResult) -> dict[str, Any]:
    """The trainer state before generation 1: the checkpointed pytree.

    ``neat`` is the whole :class:`~neatq_jax.genome.NeatState` (population,
    species and stagnation records, innovation record, threshold, generation,
    key data); ``totals`` the run's counters as int64 numpy scalars (no int32
    overflow); ``solution`` the solving episode's record (:func:`no_solution`
    until one is found: the genome with its learned weights, the padded trace,
    its length and return).
    """
    return {
        "neat": neat_state,
        "totals": {k: np.zeros((), np.int64) for k in _TOTALS},
        "solution": no_solution(neat_state.population, out),
    }


def train_neatq(
    cfg: C.Config,
    run: RunDir,
    progress: Progress,
    task: NQ.Task,
    neat: G.NeatParams,
    scoring: Scoring,
    thesis: dict[str, Any],
    *,
    resume: bool = False,
    force: bool = False,
) -> dict[str, Any]:
    """Evolve with NEAT+Q until an episode succeeds or generations run out.

    The solving episode (the thesis reports this one) is scored from its trace
    and written to ``solving_episode.csv``; the solution's deterministic greedy
    rollout (no exploration, no learning) to ``trajectory.csv``.

    Checkpoints go to ``run/checkpoints`` after every ``checkpoint.every``
    generations (step = generations done; step 0 is the initial state) and after
    the last one (the solving one, if any). With ``resume`` the latest good
    checkpoint is restored and evolution goes on with the next generation; a
    generation is a pure function of (state, generation number), so the result
    equals an uninterrupted run's except :data:`WALL_TIME_FIELDS`. ``force``
    accepts a config that differs from the checkpoint's.
    """
    qp = q_params(cfg)
    generations = cfg["neatq"]["generations"]
    key = jax.random.key(cfg["seed"])
    k_init, k_run = jax.random.split(key)
    validate_groups(cfg)
    mesh = NQ.group_mesh(qp.groups)
    if mesh is not None:
        progress.message(
            f"neatq: {qp.groups} selection groups over {mesh.size} devices"
        )
    start = time.perf_counter()
    neat_state = G.init(k_init, neat)
    t0 = time.perf_counter()
    # Lowered (traced) now for the result's shapes, which the restore template
    # needs; compiled only when a generation is to run.
    lowered = _run_groups.lower(
        neat_state.population, jax.random.fold_in(k_run, 1), task, neat, qp, mesh
    )
    compile_s = time.perf_counter() - t0
    compiled = None
    state = initial_state(
        neat_state, jax.eval_shape(NQ.merge_groups, lowered.out_info)
    )

    with Checkpointer(run, cfg) as ckpt, GracefulStop() as stop:
        session = Session.for_generations(
            ckpt, stop, run, lambda: state["solution"]["generation"],
            start=start, compile_s=compile_s
        )
        gen, state = session.begin_generations(
            state, generations, resume=resume, force=force, progress=progress
        )

        def stop_here() -> Interrupted:
            """Save the last complete generation and build the stop to raise."""
            return session.stop_after_generation(gen, state, generations)

        progress.start(generations, "generations")
        while gen < generations and not state["solution"]["generation"]:
            if stop.requested:  # arrived before the first generation
                raise stop_here()
            gen += 1
            t0 = time.perf_counter()
            if compiled is None:
                compiled = lowered.compile()
                session.compile_s += time.perf_counter() - t0
                t0 = time.perf_counter()
            population = state["neat"].population
            gen_key = jax.random.fold_in(k_run, gen)
            res = jax.block_until_ready(
                _merge_groups(call_placed(compiled, population, gen_key))
            )
            seconds = time.perf_counter() - t0
            totals = _add_totals(state["totals"], res)
            if bool(res.solved):
                genome = G.take(population, int(res.solved_individual))
                solution = {
                    "generation": np.asarray(gen, np.int64),
                    "genome": jax.device_get(
                        G.write_back_weights(genome, res.solved_weights)
                    ),
                    "trace": np.asarray(res.solved_trace),
                    "length": np.asarray(int(res.solved_length), np.int64),
                    "return": np.asarray(res.solved_return),
                }
                state = dict(state, totals=totals, solution=solution)
                metrics: dict[str, Any] = {}
            else:
                pop = _inherit(population, res, qp)
                neat_state, m = G.tell(
                    state["neat"]._replace(population=pop), res.fitness, None, neat
                )
                state = dict(state, neat=neat_state, totals=totals)
                metrics = {k: v.item() for k, v in jax.device_get(m).items()}
            record = _record(gen, res, metrics, seconds, session.wall())
            run.append_metrics(record)  # before the save: it records the length
            if stop.requested:
                raise stop_here()
            solved = bool(res.solved)
            # A solved generation ends the run: always save it (the record).
            session.save(gen, state, force=solved)
            progress.update(
                gen,
                f"best {record['best_fitness']:7.3f}  "
                f"{record['env_steps_per_s'] / 1e6:5.2f} M steps/s"
                + ("  SOLVED" if solved else ""),
            )
        session.save(gen, state, force=True)
    wall_s, compile_s = session.wall(), session.compile_time()
    progress.finish()
    totals = {k: int(v) for k, v in state["totals"].items()}
    solution = state["solution"]
    solved = bool(solution["generation"])
    summary: dict[str, Any] = {
        "task": cfg["task"],
        "solved": solved,
        "generation_solved": int(solution["generation"]) if solved else None,
        "generations_run": gen,
        "pop_size": neat.pop_size,
        **totals,
        "lane_utilisation": totals["env_steps"] / max(totals["lane_steps"], 1),
    }
    if solved:
        # Written from the record, so a resume of a finished run rewrites it too.
        rows = solution["trace"][: int(solution["length"])]
        write_trace(run, "solving_episode.csv", rows, scoring)
        genome = solution["genome"]
        run.write_json("solution.json", genome_to_json(genome))
        summary["hidden_nodes"] = int(G.num_hidden(genome))
        summary["enabled_connections"] = int(G.num_enabled(genome))
        summary["solving_episode"] = {
            **scoring.score(rows),
            "return": float(solution["return"]),
            "env_steps": int(solution["length"]),
        }
        summary["greedy"], summary["exploring"] = evaluate_solution(
            genome, task, neat, scoring, run, qp.epsilon, exploring_key(cfg)
        )
    summary.update(
        {
            "wall_time_s": wall_s,
            "compile_time_s": compile_s,
            "env_steps_per_s": totals["env_steps"] / max(wall_s - compile_s, 1e-9),
            "thesis": thesis,
            # Apply to summary.json and to every metrics.jsonl line.
            "wall_time_fields": list(WALL_TIME_FIELDS),
        }
    )
    run.write_json("summary.json", summary)
    return summary


class Experiment(NamedTuple):
    """A NEAT+Q experiment module's ``train`` and ``evaluate``, from its task."""

    make_task: Callable[[C.Config], NQ.Task]
    n_inputs: int
    n_outputs: int
    scoring: Callable[[NQ.Task], Scoring]
    thesis: dict[str, Any]

    def neat_of(self, cfg: C.Config) -> G.NeatParams:
        """The NEAT parameters of a resolved config."""
        return neat_params(cfg["neat"], self.n_inputs, self.n_outputs)

    def train(self, cfg: C.Config, run: RunDir, progress: Progress, *,
              resume: bool = False, force: bool = False) -> dict[str, Any]:
        """Run NEAT+Q on the task; write the run directory; return the summary."""
        tk = self.make_task(cfg)
        return train_neatq(cfg, run, progress, tk, self.neat_of(cfg),
                           self.scoring(tk), self.thesis, resume=resume, force=force)

    def evaluate(self, run: RunDir) -> dict[str, Any]:
        """Re-run the greedy rollout of a run's saved ``solution.json``."""
        return evaluate_run(run, self.make_task, self.neat_of, self.scoring)

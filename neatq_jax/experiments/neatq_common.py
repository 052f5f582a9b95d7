"""The NEAT+Q generation loop shared by the pendulum and walker experiments.

Each generation is one compiled :func:`neatq_jax.neatq.run_generation` call (all
episodes, all lanes, TD learning included), then the learned weights are written
back (Lamarckian) and NEAT reproduces. ``metrics.jsonl`` gets one line per
generation; the solving episode's network goes to ``solution.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments.xor import genome_from_json, genome_to_json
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
            lanes, "concurrent episodes for IE (0: one per individual)", lo=0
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


def evaluate_greedy(genome: G.Genome, task: NQ.Task, neat: G.NeatParams,
                    scoring: Scoring, run: RunDir) -> dict[str, Any]:
    """Greedy rollout of a solution: metrics, and ``trajectory.csv`` in ``run``."""
    rollout = jax.jit(NQ.greedy_rollout, static_argnums=(2, 3))
    rows, rewards, live = jax.device_get(
        rollout(G.dense_weights(genome), genome, task, neat))
    rows = rows[live]
    write_trace(run, "trajectory.csv", rows, scoring)
    return {**scoring.score(rows), "return": float(np.sum(rewards)),
            "env_steps": int(live.sum())}


def evaluate_run(run: RunDir, make_task: Callable[[C.Config], NQ.Task],
                 neat_of: Callable[[C.Config], G.NeatParams],
                 scoring_of: Callable[[NQ.Task], Scoring]) -> dict[str, Any]:
    """``neatq evaluate``: re-run the greedy rollout of a run's ``solution.json``."""
    from neatq_jax.experiments import load

    cfg, _ = load(run.file("config.toml"))
    try:
        data = json.loads(run.file("solution.json").read_text())
    except OSError:
        raise C.ConfigError(
            f"{run.path}: no solution.json (the run did not solve)") from None
    neat, task = neat_of(cfg), make_task(cfg)
    genome = genome_from_json(data, neat)
    return {"task": cfg["task"],
            "greedy": evaluate_greedy(genome, task, neat, scoring_of(task), run)}


def train_neatq(
    cfg: C.Config,
    run: RunDir,
    progress: Progress,
    task: NQ.Task,
    neat: G.NeatParams,
    scoring: Scoring,
    thesis: dict[str, Any],
) -> dict[str, Any]:
    """Evolve with NEAT+Q until an episode succeeds or generations run out.

    The solving episode (the thesis reports this one) is scored from its trace
    and written to ``solving_episode.csv``; the solution's deterministic greedy
    rollout (no exploration, no learning) to ``trajectory.csv``.
    """
    qp = q_params(cfg)
    generations = cfg["neatq"]["generations"]
    key = jax.random.key(cfg["seed"])
    k_init, k_run = jax.random.split(key)
    gen_fn = jax.jit(NQ.run_generation, static_argnums=(2, 3, 4, 5))
    try:
        sharding = NQ.lane_sharding(qp.num_lanes(neat.pop_size))
    except ValueError as err:
        raise C.ConfigError(f"neatq.lanes: {err}") from None
    if sharding is not None:
        progress.message(f"neatq: lanes sharded over {jax.device_count()} devices")
    inherit = jax.jit(NQ.inherit, static_argnums=2)
    start = time.perf_counter()
    state = G.init(k_init, neat)
    compile_s = 0.0
    totals = {"env_steps": 0, "episodes": 0, "lane_steps": 0, "nan_episodes": 0}
    solution = None
    progress.start(generations, "generations")
    gen = 0
    for gen in range(1, generations + 1):
        t0 = time.perf_counter()
        gen_key = jax.random.fold_in(k_run, gen)
        if gen == 1:
            compiled = gen_fn.lower(
                state.population, gen_key, task, neat, qp, sharding
            ).compile()
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
        res = jax.block_until_ready(compiled(state.population, gen_key))
        seconds = time.perf_counter() - t0
        pop = inherit(state.population, res, qp)
        totals["env_steps"] += int(res.env_steps)
        totals["episodes"] += int(res.episodes_done)
        totals["lane_steps"] += int(res.lane_steps)
        totals["nan_episodes"] += int(res.nan_episodes)
        if bool(res.solved):
            index = int(res.solved_individual)
            genome = G.take(state.population, index)
            solution = (
                gen,
                jax.device_get(G.write_back_weights(genome, res.solved_weights)),
            )
            rows = np.asarray(res.solved_trace)[: int(res.solved_length)]
            write_trace(run, "solving_episode.csv", rows, scoring)
            solving_episode = {
                **scoring.score(rows),
                "return": float(res.solved_return),
                "env_steps": int(res.solved_length),
            }
            metrics: dict[str, Any] = {}
        else:
            state, m = G.tell(state._replace(population=pop), res.fitness, None, neat)
            metrics = {k: v.item() for k, v in jax.device_get(m).items()}
        record = _record(gen, res, metrics, seconds, time.perf_counter() - start)
        run.append_metrics(record)
        progress.update(
            gen,
            f"best {record['best_fitness']:7.3f}  "
            f"{record['env_steps_per_s'] / 1e6:5.2f} M steps/s"
            + ("  SOLVED" if solution else ""),
        )
        if solution is not None:
            break
    wall_s = time.perf_counter() - start
    progress.finish()
    summary: dict[str, Any] = {
        "task": cfg["task"],
        "solved": solution is not None,
        "generation_solved": solution[0] if solution else None,
        "generations_run": gen,
        "pop_size": neat.pop_size,
        **totals,
        "lane_utilisation": totals["env_steps"] / max(totals["lane_steps"], 1),
    }
    if solution is not None:
        genome = solution[1]
        run.write_json("solution.json", genome_to_json(genome))
        summary["hidden_nodes"] = int(G.num_hidden(genome))
        summary["enabled_connections"] = int(G.num_enabled(genome))
        summary["solving_episode"] = solving_episode
        summary["greedy"] = evaluate_greedy(genome, task, neat, scoring, run)
    summary.update(
        {
            "wall_time_s": wall_s,
            "compile_time_s": compile_s,
            "env_steps_per_s": totals["env_steps"] / max(wall_s - compile_s, 1e-9),
            "thesis": thesis,
            "wall_time_fields": ["wall_time_s", "compile_time_s", "env_steps_per_s"],
        }
    )
    run.write_json("summary.json", summary)
    return summary

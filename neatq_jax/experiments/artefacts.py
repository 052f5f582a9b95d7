"""What a NEAT+Q run leaves behind, and ``neatq evaluate`` of it.

Files (columns are documented in the README):

- ``solution.json``: the run's network (:func:`network_json`): the solving one,
  or for an unsolved run the best one so far, with its learned weights, the
  names of its inputs and actions, its generation and its score;
- ``solving_episode.csv``: the episode that met the success test, per step;
- ``trajectory.csv``: the network's frozen greedy episode from the task's start.

A network is judged frozen (no learning) four ways (:func:`judge_network`):
``greedy`` (ε = 0 from the task's start), ``alone`` (a greedy episode from that
start played alone, one episode on one lane: the shapes of a user's plain loop),
``exploring`` (the success rate of :data:`EXPLORING_EPISODES` ε-greedy
episodes) and ``perturbed`` (the success rate of greedy episodes from perturbed
starts).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax._threefry import UnrolledJit
from neatq_jax.genome.evolve import FAST_COMPILE
from neatq_jax.genome.io import (
    GenomeError,
    genome_from_json,
    genome_to_json,
    node_names,
)
from neatq_jax.neatq import observe
from neatq_jax.rundir import RunDir

# Frozen ε-greedy episodes replayed per network: how much of its success is
# exploration luck (summary "exploring"); 100 give the rate to about ±5 %.
EXPLORING_EPISODES = 100
# Greedy episodes from perturbed starts in a summary (summary "perturbed").
PERTURBED_EPISODES = 100
FORMAT = 1

# The random bits' hash unrolled: the same bits, compiled faster (_threefry).
_rollouts = UnrolledJit(jax.vmap(NQ.policy_rollout, (None, None, None, None, None, 0,
                                                     0, None)), static_argnums=2)
_frozen = UnrolledJit(NQ.frozen_outcomes, static_argnums=4)


def eval_key(seed: int, purpose: int) -> jax.Array:
    """The fixed key of one kind of evaluation of a run (derived from its seed)."""
    return jax.random.fold_in(jax.random.key(seed), purpose)


EXPLORING_KEY, PERTURBED_KEY, ALONE_KEY = 0x5EED, 0x9E27, 0xA10E


def write_trace(run: RunDir | None, name: str, rows: np.ndarray,
                fields: Sequence[str], dt: float) -> None:
    """Trace rows ``[T, F]`` as CSV with a leading time column (nothing if no run)."""
    if run is None:
        return
    t = dt * np.arange(1, rows.shape[0] + 1)
    body = ((f"{t[i]:.6g}", *(f"{v:.6g}" for v in rows[i])) for i in range(t.size))
    run.write_csv(name, ("t", *fields), body)


def network_json(genome: G.Genome, program: Any, *, solved: bool, generation: int,
                 score: float | None, stats: Any) -> dict[str, Any]:
    """``solution.json``: the genome with names, where it came from and (for
    running observation scaling) the statistics it ran with."""
    task = program.task
    inputs = list(getattr(task, "observation_names", ()))
    if len(inputs) != program.neat.n_inputs:
        inputs = [f"obs_{i}" for i in range(program.neat.n_inputs)]
    actions = list(getattr(task, "action_names", ()))
    if len(actions) != program.neat.n_outputs:
        actions = [f"action_{i}" for i in range(program.neat.n_outputs)]
    names = node_names(program.neat, inputs, actions)
    return {
        "format": FORMAT,
        "task": program.cfg["task"],
        "kind": "solution" if solved else "best",
        "solved": solved,
        "success_test": program.engine.success,
        "generation": generation,
        "score": score,
        "inputs": inputs,
        "actions": actions,
        "observation_stats": (jax.tree.map(lambda x: np.asarray(x).tolist(),
                                           stats._asdict())
                              if program.setup.scaling.mode == "running" else None),
        **genome_to_json(genome, names),
    }


def read_network(run: RunDir) -> dict[str, Any]:
    """A run's ``solution.json`` as a dict; a missing or malformed file is a
    one-line ConfigError."""
    path = run.file("solution.json")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise C.ConfigError(f"{run.path}: no solution.json (did the run finish its "
                            "first generation?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise C.ConfigError(f"{path}: unreadable ({_one_line(err)})") from None
    if not isinstance(data, dict):
        raise C.ConfigError(f"{path}: not a JSON object")
    return data


def genome_of(data: dict[str, Any], neat: G.NeatParams, run: RunDir) -> G.Genome:
    """The genome of a ``solution.json``; malformed genes are a one-line error."""
    try:
        return genome_from_json(data, neat)
    except GenomeError as err:
        raise C.ConfigError(f"{run.file('solution.json')}: {err}") from None


def stats_of(data: dict[str, Any], n_obs: int) -> observe.ObsStats:
    """The observation statistics a saved network ran with (defaults if none)."""
    saved = data.get("observation_stats")
    if not saved:
        return observe.initial_stats(n_obs)
    try:
        stats = observe.ObsStats(
            np.float32(saved["count"]), np.asarray(saved["mean"], np.float32),
            np.asarray(saved["m2"], np.float32))
    except (KeyError, TypeError, ValueError, OverflowError):
        raise C.ConfigError("solution.json: malformed observation_stats") from None
    if stats.mean.shape != (n_obs,) or stats.m2.shape != (n_obs,):
        raise C.ConfigError(f"solution.json: observation_stats are not for "
                            f"{n_obs} observation entries")
    values = np.concatenate([[stats.count], stats.mean, stats.m2])
    if not np.isfinite(values).all() or stats.count < 0 or (stats.m2 < 0).any():
        raise C.ConfigError("solution.json: observation_stats hold negative, NaN "
                            "or infinite values")
    return stats


def _one_line(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__


# The evaluation's inputs, each set built by one compiled program (op by op they
# were about 20 small programs, 0.8 s of compiling in a fresh process), compiled
# fast: they only draw keys and move weights, which no optimisation level changes.
@partial(jax.jit, static_argnums=3, compiler_options=FAST_COMPILE)
def _judge_inputs(key: jax.Array, genome: G.Genome, epsilon: jax.Array, n: int
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Keys ``[n + 1]``, ε ``[n + 1]`` (0 for the greedy episode 0) and the dense
    weights ``[N, N]`` of ``judge_network``'s episodes."""
    eps = jnp.full((n + 1,), epsilon, jnp.float32).at[0].set(0.0)
    return jax.random.split(key, n + 1), eps, G.dense_weights(genome)


@partial(jax.jit, static_argnums=2, compiler_options=FAST_COMPILE)
def _perturbed_inputs(key: jax.Array, genome: G.Genome, episodes: int
                      ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Weights ``[E, N, N]``, node kinds ``[E, N]``, relaxation caps ``[E]`` and
    keys ``[E]`` of ``episodes`` frozen episodes of one network."""
    def rep(x):
        return jnp.broadcast_to(x, (episodes, *x.shape))

    return (rep(G.dense_weights(genome)), rep(genome.node_kind),
            rep(G.max_iterations(genome)), jax.random.split(key, episodes))


@partial(jax.jit, compiler_options=FAST_COMPILE)
def _network_size(genome: G.Genome) -> tuple[jax.Array, jax.Array]:
    """Hidden nodes and enabled connections of one network."""
    return G.num_hidden(genome), G.num_enabled(genome)


def judge_network(genome: G.Genome, program: Any, stats: Any, run: RunDir | None,
                  perturb: int = PERTURBED_EPISODES, starts: Any = None
                  ) -> dict[str, Any]:
    """Frozen ``greedy``, ``exploring`` and ``perturbed`` results of a network
    (``stats``: the observation statistics it ran with; ``starts``: the perturbed
    starts' params, by default the task's).

    The greedy episode's trace goes to ``run``'s ``trajectory.csv`` (if ``run``).
    """
    setup, cfg = program.setup, program.cfg
    n = EXPLORING_EPISODES
    keys, eps, w = _judge_inputs(eval_key(cfg["seed"], EXPLORING_KEY), genome,
                                 program.hp.epsilon, n)
    rows, rewards, live, won = jax.device_get(_rollouts(
        w, genome, program.frozen, program.setup.standard, program.hp, keys, eps,
        stats))
    greedy_rows = rows[0][live[0]]
    write_trace(run, "trajectory.csv", greedy_rows, program.spec.trace_fields,
                setup.scoring.dt)
    greedy = {**setup.scoring.score(greedy_rows), "success": bool(won[0]),
              "return": float(np.sum(rewards[0])), "env_steps": int(live[0].sum())}
    exploring = {"episodes": n, "epsilon": program.cfg["neatq"]["epsilon"],
                 "success_rate": float(np.mean(won[1:])),
                 "mean_return": float(np.mean(np.sum(rewards[1:], axis=-1)))}
    return {"greedy": greedy, "alone": alone(genome, program, stats),
            "exploring": exploring,
            "perturbed": perturbed(genome, program, stats, perturb, starts)}


def alone(genome: G.Genome, program: Any, stats: Any) -> dict[str, Any]:
    """A greedy episode from the task's standard start played alone (a random
    start drawn from the run seed's key): one episode on one lane of the frozen
    program (``program.frozen_alone``), the test of ``greedy_alone``.

    XLA compiles a batch of one to other (scalar) code than a batch of many, and
    a long frozen walk can hinge on the last bit of rounding, so a network can
    pass the batched ``greedy`` episode and fall here, as in a user's plain loop
    (``examples/play.py``; tests/test_examples.py)."""
    out = perturbed_outcomes(genome, program, stats, 1, program.setup.standard,
                             eval_key(program.cfg["seed"], ALONE_KEY),
                             program.frozen_alone)
    return {"success": bool(out.success[0]), "return": float(out.ret[0]),
            "env_steps": int(out.length[0])}


def perturbed_outcomes(genome: G.Genome, program: Any, stats: Any, episodes: int,
                       starts: Any = None, key: jax.Array | None = None,
                       frozen: NQ.Frozen | None = None) -> Any:
    """Per-episode outcomes (``[episodes]`` each) of frozen greedy episodes from
    perturbed starts: ``starts`` their params (default the task's
    ``setup.perturbed``), ``key`` their draws (default the run seed's evaluation
    key; episode i resets from ``jax.random.split(key, episodes)[i]``), played on
    ``frozen``'s lanes (default the program's)."""
    starts = program.setup.perturbed if starts is None else starts
    key = eval_key(program.cfg["seed"], PERTURBED_KEY) if key is None else key
    return jax.device_get(_frozen(*_perturbed_inputs(key, genome, episodes),
                                  frozen or program.frozen, starts, program.hp,
                                  stats))


def perturbed(genome: G.Genome, program: Any, stats: Any, episodes: int,
              starts: Any = None) -> dict[str, Any]:
    """Success rate of ``episodes`` frozen greedy episodes from perturbed starts
    (``starts``: their params, by default the task's ``setup.perturbed``)."""
    starts = program.setup.perturbed if starts is None else starts
    out = perturbed_outcomes(genome, program, stats, episodes, starts)
    return {"episodes": episodes, "success_rate": float(np.mean(out.success)),
            "mean_return": float(np.mean(out.ret)),
            "mean_steps": float(np.mean(out.length)),
            "start_noise": list(getattr(starts, "start_noise", ()))}


def summary_notes(summary: dict[str, Any]) -> list[str]:
    """One-line notes on what a finished run's summary shows and a user should
    know: padded sizes that bound it, and networks that never settled."""
    notes = []
    if "capacity" in summary and (note := G.capacity_note(summary["capacity"])):
        notes.append(note)
    if capped := summary.get("capped_relaxations"):
        notes.append(f"note: {capped} forward passes ran the relaxation's whole cap "
                     "(neat.iters_per_connection × genes sweeps): networks that do "
                     "not settle, which slow their whole selection group "
                     "(metrics.jsonl capped_relaxations; README, Known gaps)")
    return notes


def run_online_return(records: list[dict[str, Any]]) -> float | None:
    """The mean return of every learning episode of the run, from the generations'
    ``online_return`` and ``episodes`` (None when no generation has one)."""
    rows = [(r["online_return"], r["episodes"]) for r in records
            if r.get("online_return") is not None and r.get("episodes")]
    if not rows:
        return None
    return sum(value * n for value, n in rows) / sum(n for _, n in rows)


def group_balance(group_steps: Any) -> float | None:
    """Mean over max of the groups' loop steps × lanes, summed over generations:
    ``group_steps`` rows ``[G]``, one per generation. With a device per group
    (the groups then play side by side) it is the share of the devices' loop
    time not spent waiting for the slowest group; it depends on the groups
    only, not on the devices (1 with one group; None without rows)."""
    rows = [np.asarray(r, np.float64) for r in group_steps]
    slowest = sum(r.max() for r in rows)
    return float(sum(r.mean() for r in rows) / slowest) if slowest else None


def run_group_balance(records: list[dict[str, Any]]) -> float | None:
    """The run's group balance (``group_balance``) from the
    generations' ``group_lane_steps`` (None when no generation has them)."""
    return group_balance([r["group_lane_steps"] for r in records
                          if r.get("group_lane_steps")])


def finish_neatq(program: Any, state: dict[str, Any], steps: int,
                 timing: dict[str, float]) -> dict[str, Any]:
    """Write ``solution.json``, the episode CSVs; return the run's summary."""
    run, scoring = program.run, program.setup.scoring
    totals = {k: int(v) for k, v in state["totals"].items()}
    records = run.metrics_records()
    sol = state["solution"]
    solved = bool(sol["generation"])
    record = sol if solved else state["best"]
    genome = record["genome"]
    summary: dict[str, Any] = {
        "task": program.cfg["task"],
        "success_test": program.engine.success,
        "solved": solved,
        "generation_solved": int(sol["generation"]) if solved else None,
        "generations_run": steps,
        "pop_size": program.neat.pop_size,
        **totals,
        "lane_utilisation": totals["env_steps"] / max(totals["lane_steps"], 1),
        "capacity": G.capacity_summary(records, program.neat),
        "capped_relaxations": sum(int(r.get("capped_relaxations") or 0)
                                  for r in records),
        "online_return": run_online_return(records),
        "group_balance": run_group_balance(records),
    }
    score = None if solved else float(record["score"])
    if not solved and not np.isfinite(record["score"]):  # stopped before gen 1
        genome = jax.tree.map(lambda x: np.asarray(x[0]), state["neat"].population)
        score = None
    run.write_json("solution.json", network_json(
        genome, program, solved=solved, generation=int(record["generation"]),
        score=score, stats=state["obs_stats"]))
    hidden, enabled = jax.device_get(_network_size(genome))
    summary["hidden_nodes"], summary["enabled_connections"] = int(hidden), int(enabled)
    if solved:
        rows = sol["trace"][: int(sol["length"])]
        write_trace(run, "solving_episode.csv", rows, program.spec.trace_fields,
                    scoring.dt)
        summary["solving_episode"] = {**scoring.score(rows),
                                      "return": float(sol["return"]),
                                      "env_steps": int(sol["length"])}
    # After training (not in wall_time_s): what the run costs beyond finding it.
    t0 = time.perf_counter()
    summary.update(judge_network(genome, program, state["obs_stats"], run))
    summary["evaluation_time_s"] = time.perf_counter() - t0
    busy = timing["wall_time_s"] - timing["compile_time_s"]
    summary["env_steps_per_s"] = totals["env_steps"] / max(busy, 1e-9)
    summary["thesis"] = program.setup.thesis
    return summary

"""NEAT+Q on any task: the generation step, the success tests and the artefacts.

:class:`NeatQProgram` is the :class:`~neatq_jax.training.Program` of every NEAT+Q
experiment (the thesis' pendulum and walker, gymnax environments, a user's own
task). One step is one generation: one compiled :func:`neatq_jax.neatq.run_groups`
call (all episodes, all lanes, TD learning included; the selection groups split
over the devices), merged on one device; then the success test, the run records,
inheritance (Lamarckian or Darwinian) and NEAT's ``tell``.

Success (``neatq.success``):

- ``"online"`` (the thesis): the first learning, exploring episode that meets the
  task's test ends the run; that network, with its weights at that moment, is
  the solution;
- ``"greedy"``: after each generation every individual's learned network is run
  frozen (ε = 0, no learning) from ``neatq.greedy_episodes`` starts; the
  highest-scoring one that meets the test from all of them is the solution.

The trainer state (:meth:`NeatQProgram.initial_state`) is the whole NEAT state,
the run totals, the solution and best-network records and the observation
statistics: one pytree, checkpointed.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax import resources, training
from neatq_jax._threefry import UnrolledJit
from neatq_jax.checkpoint import warn
from neatq_jax.devices import call_placed, on_default_device, side_device
from neatq_jax.experiments import artefacts, sections
from neatq_jax.experiments.artefacts import _frozen, _rollouts, group_balance
from neatq_jax.genome.evolve import FAST_COMPILE
from neatq_jax.neatq import observe
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import base

WALL_TIME_FIELDS = ("wall_time_s", "compile_time_s", "env_steps_per_s",
                    "greedy_test_s", "neat_s", "evaluation_time_s")
_TOTALS = ("env_steps", "episodes", "lane_steps", "nan_episodes", "greedy_episodes",
           "greedy_env_steps")


class Scoring(NamedTuple):
    """How an experiment reads an episode's trace rows ``[T, F]``."""

    fields: tuple[str, ...]  # column names of a trace row
    dt: float  # seconds per step
    score: Callable[[np.ndarray], dict[str, Any]]  # metrics of a trace


class TaskSetup(NamedTuple):
    """A NEAT+Q experiment's task, as built from a resolved config.

    Three params of one task: ``params`` for the learning episodes (their starts
    may be perturbed for training), ``standard`` for the task's standard start
    (the greedy test, the trajectory, the exploring replays) and ``perturbed`` for
    robustness (``neatq evaluate --perturb``, ``neatq.greedy_perturbed``).
    """

    task: Any
    params: Any
    scaling: observe.ObsScaling
    scoring: Scoring
    standard: Any
    perturbed: Any
    thesis: dict[str, Any]


def engine_config(cfg: C.Config) -> NQ.EngineConfig:
    """The static engine settings of a resolved config."""
    q = cfg["neatq"]
    fields = {f: q[f] for f in NQ.EngineConfig.__dataclass_fields__ if f in q}
    return NQ.EngineConfig(**fields, **cfg["quirks"])


def hyper_of(cfg: C.Config) -> NQ.Hyper:
    """The traced learning constants of a resolved config."""
    q = cfg["neatq"]
    values = {f: q[f] for f in NQ.Hyper._fields if f in q}
    if values.get("target_return") is None:
        values["target_return"] = float("inf")  # tasks that test success themselves
    return NQ.hyper(**values)


# Module-level jits with the static parts static: repeated runs in one process
# (tests, notebooks, resumes) reuse the compiled programs.
# The random bits' hash unrolled: the same bits, compiled faster (_threefry).
_run_groups = UnrolledJit(NQ.run_groups, static_argnums=(3, 5, 6, 7, 8, 10))
# Merged on one device, apart from the groups' program: merged inside it, a group
# that finished early would wait in a cross-device collective for the others.
_merge_groups = jax.jit(NQ.merge_groups, static_argnums=1)
_inherit = jax.jit(NQ.inherit, static_argnums=2)
_merge_stats = jax.jit(observe.merge)


@jax.jit
def _write_back(genome: G.Genome, w: jax.Array) -> G.Genome:
    """One genome with dense weights written into its enabled genes: the exact
    learned weights (finite, not capped), so the saved network is the one that
    played."""
    return G.write_back_weights(genome, w)


@partial(jax.jit, compiler_options=FAST_COMPILE)  # indexing only
def _individual(pop: G.Population, weights: jax.Array, index: jax.Array
                ) -> tuple[G.Genome, jax.Array]:
    """Genome ``index`` of ``pop`` and its learned weights ``weights[index]``
    ``[N, N]`` (one program, where indexing leaf by leaf compiled a dozen)."""
    return G.take(pop, index), weights[index]


@jax.jit
def _dense(pop: G.Population) -> jax.Array:
    """Dense weights ``[P, N, N]`` of a population."""
    return jax.vmap(G.dense_weights)(pop)


@jax.jit
def _iters(pop: G.Population) -> jax.Array:
    """Relaxation caps ``[P]`` (3 × genes)."""
    return jax.vmap(G.max_iterations)(pop)


def saved_individual(passed: np.ndarray, score: np.ndarray) -> int:
    """The individual a greedy-criterion run saves of those that passed the
    greedy test ``[P]`` (bool): the one with the highest NEAT score ``[P]``."""
    return int(np.argmax(np.where(passed, score, -np.inf)))


def scaled_starts(perturbed: Any, scale: float) -> Any:
    """The task's perturbed-start params with their ``start_noise`` times ``scale``
    (the greedy test's ``greedy_perturbed_scale``); a task whose params carry no
    ``start_noise`` admits only scale 1."""
    if scale == 1.0:
        return perturbed
    noise = getattr(perturbed, "start_noise", None)
    if noise is None or not dataclasses.is_dataclass(perturbed):
        raise C.ConfigError("neatq.greedy_perturbed_scale: this task's params have "
                            "no start_noise to scale; leave it at 1")
    return dataclasses.replace(perturbed, start_noise=tuple(
        scale * float(x) for x in noise))


def candidate_keys(key: jax.Array, starts: int) -> jax.Array:
    """``starts`` reset keys of one greedy test."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(starts))


class NeatQProgram(training.SolvingGenerations):
    """The generational loop of NEAT+Q on one task (module docstring)."""

    wall_time_fields = WALL_TIME_FIELDS

    def __init__(self, cfg: C.Config, run: RunDir, setup: TaskSetup,
                 neat: G.NeatParams, progress: Any = None):
        # Python scalars in a task's params become arrays once: every compiled
        # program then sees the same argument types.
        setup = setup._replace(params=_as_arrays(setup.params),
                               standard=_as_arrays(setup.standard),
                               perturbed=_as_arrays(setup.perturbed))
        self.cfg, self.run, self.setup, self.neat = cfg, run, setup, neat
        self.task, self.params = setup.task, setup.params
        self.spec = base.episode_spec(self.task, self.params)
        self.engine = engine_config(cfg)
        self.hp = hyper_of(cfg)
        self.total = cfg["neatq"]["generations"]
        self.greedy_starts = cfg["neatq"]["greedy_episodes"]
        self.robust_episodes = cfg["neatq"]["greedy_perturbed"]
        self.robust_rate = cfg["neatq"]["greedy_perturbed_rate"]
        self.confirm_episodes = cfg["neatq"]["greedy_confirm"]
        self.alone = cfg["neatq"]["greedy_alone"]
        self.robust_starts = scaled_starts(setup.perturbed,
                                           cfg["neatq"]["greedy_perturbed_scale"])
        self.score = cfg["neatq"]["score"]
        self.score_episodes = cfg["neatq"]["score_episodes"]
        key = jax.random.key(cfg["seed"])
        self.k_init, self.k_run = jax.random.split(key)
        self.mesh = NQ.group_mesh(self.engine.groups)
        if self.mesh is not None and progress is not None:
            progress.message(f"neatq: {self.engine.groups} selection groups over "
                             f"{self.mesh.size} devices")
        self.frozen = NQ.Frozen(self.task, self.spec, neat, setup.scaling)
        # One lane, one episode a call: the shapes of a user's own loop, whose
        # float32 rounding a batched program need not share.
        self.frozen_alone = self.frozen._replace(lanes=1)
        self._compiled: Any = None

    # -- state -----------------------------------------------------------------

    def initial_state(self) -> dict[str, Any]:
        """The trainer state before generation 1 (fixed shapes throughout).

        ``neat``: the whole NeatState; ``totals``: int64 run counters; ``solution``:
        the solving network (generation 0 = none yet) with its episode's trace;
        ``best``: the highest-scoring network so far with its learned weights;
        ``obs_stats``: the running observation statistics.
        """
        self._args0 = self.generation_args()
        if self._compiled is None:  # overlaps NEAT's compiles below (two cores)
            self._compiled = InBackground(compiled_groups, self._args0)
        neat_state = on_default_device(G.init(self.k_init, self.neat))
        _compile_tell(neat_state, self.engine, self.neat)
        genome = jax.tree.map(lambda x: np.zeros(x.shape[1:], x.dtype),
                              neat_state.population)
        trace = np.zeros((self.spec.max_steps, len(self.spec.trace_fields)), np.float32)
        zero_i = np.zeros((), np.int64)
        return {
            "neat": neat_state,
            "totals": {k: zero_i for k in _TOTALS},
            "solution": {"generation": zero_i, "genome": genome, "trace": trace,
                         "length": zero_i, "return": np.zeros((), np.float32)},
            "best": {"generation": zero_i, "genome": genome,
                     "score": np.asarray(-np.inf, np.float32)},
            "obs_stats": jax.device_get(self._obs0()),
        }

    def generation_args(self) -> tuple:
        """The generation program's arguments, abstract (shapes and statics)."""
        pop = G.init.eval_shape(self.k_init, self.neat).population
        return _abstract(self._group_args(pop, self._gen_key(1), self._obs0()))

    def _obs0(self) -> observe.ObsStats:
        return observe.initial_stats(self.spec.n_obs)

    def _gen_key(self, gen: int) -> jax.Array:
        return jax.random.fold_in(self.k_run, gen)

    def _group_args(self, pop, key, stats) -> tuple:
        return (pop, key, self.hp, self.task, self.params, self.spec, self.engine,
                self.neat, self.setup.scaling, stats, self.mesh)

    def note(self, record: dict[str, Any]) -> str:
        """Best fitness and speed; the relaxations at their cap when there were
        any (they are what slows such a generation)."""
        solved = "  SOLVED" if record["solved"] else ""
        capped = record.get("capped_relaxations")
        capped = f"  {capped} capped relaxations" if capped else ""
        return (f"best {record['best_fitness']:7.3f}  longest "
                f"{record['longest_episode_steps']:5d} steps  "
                f"{record['env_steps_per_s'] / 1e6:5.2f} M steps/s{capped}{solved}")

    # -- one generation ----------------------------------------------------------

    def _play(self, pop: G.Population, gen: int, stats: Any
              ) -> tuple[NQ.GenerationResult, np.ndarray]:
        """The generation's episodes: compiled on first use, run on the mesh; and
        each group's loop steps × lanes ``[G]``, whose spread is the time the
        faster groups' devices wait for the slowest (``group_balance``)."""
        if isinstance(self._compiled, InBackground):
            self._compiled = self._compiled.result()
        elif self._compiled is None:
            self._compiled = compiled_groups(self._args0)
        out = call_placed(self._compiled, pop, self._gen_key(gen), self.hp,
                          self.params, stats)
        res = jax.block_until_ready(_merge_groups(out, self.engine.fitness))
        return res, np.asarray(jax.device_get(out.counts.lane_steps), np.int64)

    def run_step(self, state: dict[str, Any], gen: int
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Generation ``gen``: play, test, record, then reproduce unless solved."""
        t0 = time.perf_counter()
        neat_state, stats = state["neat"], state["obs_stats"]
        pop = neat_state.population
        res, group_steps = self._play(pop, gen, stats)
        play_s = time.perf_counter() - t0
        # NEAT's reproduction needs the greedy test only to score by it: otherwise
        # it is dispatched first and runs beside the test (dropped if that solves).
        child = self._reproduce(neat_state, pop, res) if self.score == "learning" \
            else None
        test = None
        if self.engine.success == "greedy" or self.score != "learning":
            test = self._greedy_test(pop, res, gen, stats)
        if self.score != "learning":  # the frozen networks' return is the score
            returns = test["returns"] if self.score == "greedy" else \
                self._robust_returns(pop, res, gen, stats, test)
            score = jnp.asarray(returns.mean(-1), jnp.float32)
            res = res._replace(score=score, fitness=NQ.shape_fitness(
                score, res.episodes, self.engine.fitness))
        solution = self._solution(pop, res, test, gen, stats)
        state = dict(state, totals=_add_totals(state["totals"], res, test),
                     best=self._best(state["best"], pop, res, gen))
        record = self._record(gen, res, test, play_s, neat_state, group_steps)
        if gen == 1:
            self._check_q_range(record)
        if solution is not None:
            return dict(state, solution=solution), record
        t0 = time.perf_counter()
        if child is None:
            child = self._reproduce(neat_state, pop, res)
        neat_state, metrics = child
        metrics = jax.device_get(metrics)  # waits for the reproduction
        neat_state = on_default_device(neat_state)
        # The time NEAT kept the generation waiting (not what it ran beside the test).
        record["neat_s"] = time.perf_counter() - t0
        state["neat"] = neat_state
        if self.setup.scaling.mode == "running":
            state["obs_stats"] = jax.device_get(_merge_stats(stats, res.obs_sums))
        return state, {**record, **_tell_metrics(metrics)}

    def _reproduce(self, neat_state: G.NeatState, pop: G.Population,
                   res: NQ.GenerationResult) -> tuple[G.NeatState, dict[str, Any]]:
        """NEAT's next population from this generation's fitness, on the side
        device (:func:`_reproduce`)."""
        return _reproduce(neat_state, pop, res.weights, res.fitness, self.engine,
                          self.neat)

    def _check_q_range(self, record: dict[str, Any]) -> None:
        """Warn once when no learning episode of generation 1 returned as much as
        Q's floor b (Q = c · outputs + b, outputs in (0, 1)): TD targets of such
        returns lie below every output, so learning only pushes outputs down."""
        best, floor = record["best_episode_return"], self.engine.output_offset
        learns = self.engine.td_update != "off" and float(self.hp.alpha0) > 0
        if learns and best is not None and best < floor and jax.process_index() == 0:
            warn(f"every learning episode of generation 1 returned less than Q's "
                 f"floor neatq.output_offset = {floor:g} (best {best:.4g}), so TD "
                 f"can only push outputs down; set output_offset below the returns "
                 f"(docs/model.md)")

    def _greedy_test(self, pop: G.Population, res: NQ.GenerationResult, gen: int,
                     stats: Any) -> dict[str, Any]:
        """Every individual's learned network, frozen, from ``greedy_starts``
        standard starts; with ``greedy_alone``, those that pass all, again from
        the same starts one episode at a time (:meth:`_alone_pass`); those that
        pass, also from ``greedy_perturbed`` perturbed starts,
        ``greedy_perturbed_scale`` × the task's perturbation in size (a success
        rate of ``greedy_perturbed_rate`` needed), and those that pass that, from
        ``greedy_confirm`` fresh ones at the same rate."""
        t0 = time.perf_counter()
        key = jax.random.fold_in(self._gen_key(gen), 0x6EED)
        out = self._frozen_test(pop.node_kind, _iters(pop), res.weights,
                                candidate_keys(key, self.greedy_starts),
                                self.setup.standard, stats)
        passed = np.array(out["success"].all(-1))
        test = {"passed": passed, "walks": passed.copy(),  # before the stages
                "keys": candidate_keys(key, self.greedy_starts),
                "returns": out["returns"], "env_steps": out["env_steps"],
                "episodes": out["episodes"]}
        if self.alone:
            idx = np.flatnonzero(passed)
            passed[idx] = self._alone_pass(pop, res, idx, test, stats)
            test["alone_passed"] = int(passed.sum())
        stages = (("robust_rate", self.robust_episodes),
                  ("confirm_rate", self.confirm_episodes))
        for stage, (field, episodes) in enumerate(stages, start=1):
            if not episodes or not passed.any():
                break
            idx = np.flatnonzero(passed)
            rate, robust = self._robust_rates(pop, res, idx, episodes,
                                              jax.random.fold_in(key, stage), stats)
            passed[idx] = rate >= self.robust_rate
            test[field] = float(rate.max())
            test["env_steps"] += robust["env_steps"]
            test["episodes"] += robust["episodes"]
        test["seconds"] = time.perf_counter() - t0
        return test

    def _robust_rates(self, pop: G.Population, res: NQ.GenerationResult,
                      idx: np.ndarray, episodes: int, key: jax.Array, stats: Any
                      ) -> tuple[np.ndarray, dict[str, Any]]:
        """Success rates ``[len(idx)]`` of the learned networks ``idx`` from
        ``episodes`` perturbed starts (the robust test's), and the test's outcomes.

        The candidates are padded to a power-of-two count (repeating them),
        so the test compiles once per size class, not once per number of
        networks that passed; the padding's episodes are not counted.
        """
        padded = np.resize(idx, 1 << (len(idx) - 1).bit_length())
        out = self._frozen_test(pop.node_kind[padded], _iters(pop)[padded],
                                res.weights[padded], candidate_keys(key, episodes),
                                self.robust_starts, stats)
        won = out["success"][: len(idx)]
        steps = out["steps"][: len(idx)]
        return won.mean(-1), {"env_steps": int(steps.sum()), "episodes": won.size}

    def _alone_pass(self, pop: G.Population, res: NQ.GenerationResult,
                    idx: np.ndarray, test: dict[str, Any], stats: Any
                    ) -> np.ndarray:
        """Whether the learned networks ``idx`` succeed from every standard start
        of ``test`` played alone ``[len(idx)]``: one episode per call of the
        frozen program on one lane, the shapes of a plain loop over the task
        (a 30 s frozen walk can hinge on the last bit of rounding). The
        episodes' cost is added to ``test``'s."""
        won = np.ones(len(idx), bool)
        for row, ind in enumerate(idx):
            for key in test["keys"]:
                out = self._frozen_test(pop.node_kind[ind:ind + 1],
                                        _iters(pop)[ind:ind + 1],
                                        res.weights[ind:ind + 1], key[None],
                                        self.setup.standard, stats,
                                        self.frozen_alone)
                test["env_steps"] += out["env_steps"]
                test["episodes"] += out["episodes"]
                if not out["success"].all():
                    won[row] = False
                    break
        return won

    def _robust_returns(self, pop, res, gen, stats, test) -> np.ndarray:
        """Frozen greedy returns ``[P, k]`` from ``score_episodes`` perturbed starts
        (their cost is added to the test's)."""
        key = jax.random.fold_in(self._gen_key(gen), 0x5C0E)
        out = self._frozen_test(pop.node_kind, _iters(pop), res.weights,
                                candidate_keys(key, self.score_episodes),
                                self.setup.perturbed, stats)
        test["env_steps"] += out["env_steps"]
        test["episodes"] += out["episodes"]
        return out["returns"]

    def _frozen_test(self, kinds, iters, weights, keys, params, stats,
                     frozen: NQ.Frozen | None = None) -> dict[str, Any]:
        """Greedy episodes of ``weights [K, N, N]``, each from every start of
        ``keys [n]`` (on ``frozen``'s lanes, default the test's): successes and
        returns ``[K, n]``."""
        n, k = keys.shape[0], weights.shape[0]

        def rep(x):
            return jnp.repeat(x, n, axis=0)

        out = jax.device_get(_frozen(rep(weights), rep(kinds), rep(iters),
                                     jnp.tile(keys, k), frozen or self.frozen, params,
                                     self.hp, stats))
        return {"success": out.success.reshape(k, n), "returns": out.ret.reshape(k, n),
                "steps": out.length.reshape(k, n), "env_steps": int(out.length.sum()),
                "episodes": n * k}

    def _solution(self, pop, res, test, gen, stats) -> dict[str, Any] | None:
        """The solution record of generation ``gen``, or None if unsolved."""
        if self.engine.success == "online":
            sol = res.solution
            if not bool(sol.found):
                return None
            ind, w = int(sol.individual), sol.weights
            genome = _individual(pop, res.weights, ind)[0]
            trace, length, ret = (np.asarray(sol.trace), int(sol.length),
                                  float(sol.ret))
        else:
            if not test["passed"].any():
                return None
            ind = saved_individual(test["passed"], np.asarray(res.score))
            genome, w = _individual(pop, res.weights, ind)
            rows, rewards, live, _ = jax.device_get(_rollouts(
                w, genome, self.frozen, self.setup.standard, self.hp, test["keys"][:1],
                jnp.zeros((1,), jnp.float32), stats))
            length = int(live[0].sum())
            trace, ret = rows[0], float(rewards[0].sum())
        genome = jax.device_get(_write_back(genome, w))
        return {"generation": np.asarray(gen, np.int64), "genome": genome,
                "trace": trace, "length": np.asarray(length, np.int64),
                "return": np.asarray(ret, np.float32)}

    def _best(self, best, pop, res, gen) -> dict[str, Any]:
        """The best-network record after this generation (highest score)."""
        score = np.asarray(res.score)
        ind = int(np.argmax(score))
        if not score[ind] > float(best["score"]):
            return best
        genome = jax.device_get(_write_back(*_individual(pop, res.weights, ind)))
        return {"generation": np.asarray(gen, np.int64), "genome": genome,
                "score": np.asarray(score[ind], np.float32)}

    def _record(self, gen, res, test, seconds, neat_state, group_steps
                ) -> dict[str, Any]:
        """The generation's ``metrics.jsonl`` line (tell's metrics come after)."""
        c = jax.device_get(res.counts)
        env_steps = int(c.env_steps)
        ids, sizes = G.species_sizes(neat_state)
        record = {
            "generation": gen,
            "best_fitness": float(np.max(res.fitness)),
            "mean_fitness": float(np.mean(res.fitness)),
            "best_score": float(np.max(res.score)),
            "mean_score": float(np.mean(res.score)),
            "online_return": _finite_or_none(online_return(res.mean_return,
                                                           res.episodes)),
            "episodes": int(c.episodes),
            "env_steps": env_steps,
            "lane_utilisation": env_steps / max(int(c.lane_steps), 1),
            "group_lane_steps": [int(n) for n in group_steps],
            "group_balance": group_balance([group_steps]),
            "nan_episodes": int(c.nan_episodes),
            "longest_episode_steps": int(c.longest),
            "best_episode_return": _finite_or_none(float(c.best_return)),
            "progress": float(c.progress),
            "capped_relaxations": int(c.capped),
            "online_success": bool(res.solution.found),
            "species_ids": ids,
            "species_sizes": sizes,
            "env_steps_per_s": env_steps / max(seconds, 1e-9),
        }
        record["solved"] = bool(res.solution.found)  # the online test; see below
        if test is not None:
            record.update(greedy_passed=int(test["passed"].sum()),
                          greedy_standard_passed=int(test["walks"].sum()),
                          greedy_best_return=float(test["returns"].min(-1).max()),
                          greedy_episodes=test["episodes"],
                          greedy_env_steps=test["env_steps"],
                          greedy_test_s=test["seconds"])
            for field in ("alone_passed", "robust_rate", "confirm_rate"):
                if field in test:
                    record[f"greedy_{field}"] = test[field]
        if self.engine.success == "greedy":
            record["solved"] = bool(test["passed"].any())
        return record

    # -- the end -----------------------------------------------------------------

    def finish(self, state: dict[str, Any], steps: int, timing: dict[str, float]
               ) -> dict[str, Any]:
        """Write the solution (or best) network, the episodes and the summary."""
        return artefacts.finish_neatq(self, state, steps, timing)


_GROUP_PROGRAMS: dict[Any, Any] = {}
_STATIC = (3, 5, 6, 7, 8, 10)  # run_groups' static arguments


def compiled_groups(args: tuple) -> Any:
    """The compiled generation for ``args`` (abstract: shapes and statics).

    Compiled ahead of time, because the trainer places its inputs on the mesh the
    program was compiled for; kept per process by its static arguments and
    shapes, so a run whose only changes are traced constants (ε, γ, N, α0, z)
    reuses it.
    """
    key = tuple(a if i in _STATIC else jax.tree.structure(a) for i, a in
                enumerate(args)) + tuple(
        (x.shape, x.dtype) for i, a in enumerate(args) if i not in _STATIC
        for x in jax.tree.leaves(a))
    if key not in _GROUP_PROGRAMS:
        _GROUP_PROGRAMS[key] = _run_groups.lower(*args).compile()
    return _GROUP_PROGRAMS[key]


class InBackground:
    """``fn(*args)`` on a daemon thread; :meth:`result` waits and re-raises.

    XLA's compile releases the GIL and is mostly single-threaded, so on two cores
    the generation program compiles while the main thread compiles NEAT's.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any):
        self._out: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn, args),
                                        daemon=True)
        self._thread.start()

    def _run(self, fn: Callable[..., Any], args: tuple) -> None:
        try:
            self._out = fn(*args)
        except BaseException as error:  # re-raised in the caller's thread
            self._error = error

    def result(self) -> Any:
        """``fn``'s return value, once it is done."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._out


def _reproduce(neat_state: G.NeatState, pop: G.Population, weights: jax.Array,
               fitness: jax.Array, engine: NQ.EngineConfig, neat: G.NeatParams
               ) -> tuple[G.NeatState, dict[str, Any]]:
    """NEAT's next population from ``fitness [P]`` and the learned ``weights [P,
    N, N]`` (kept if Lamarckian), run on :func:`side_device`: dispatched, it
    returns at once, and on its own core it runs beside the greedy test. The
    program is the default device's, so the population is the same."""
    neat_state, pop, weights, fitness = jax.device_put(
        (neat_state, pop, weights, fitness), side_device())
    pop = _inherit(pop, weights, engine.lamarckian, neat.weight_cap)
    return G.tell(neat_state._replace(population=pop), fitness, None, neat)


def _compile_tell(state: G.NeatState, engine: NQ.EngineConfig,
                  neat: G.NeatParams) -> None:
    """Compile NEAT's reproduction for ``state``'s shapes now, by running it on
    zero fitness (the result is dropped), so generation 1 does not wait for it."""
    pop = state.population
    n = pop.node_kind.shape[-1]
    weights = jnp.zeros((neat.pop_size, n, n), jnp.float32)
    fitness = jnp.zeros((neat.pop_size,), jnp.float32)
    jax.block_until_ready(_reproduce(state, pop, weights, fitness, engine, neat))


def _as_arrays(tree: Any) -> Any:
    """A pytree's leaves as JAX arrays (Python numbers included)."""
    return jax.tree.map(jnp.asarray, tree)


def _abstract(args: tuple) -> tuple:
    """``args`` with every array replaced by its shape and dtype."""
    def leaf(x):
        if isinstance(x, jax.Array):
            return jax.ShapeDtypeStruct(x.shape, x.dtype)
        return x

    return tuple(jax.tree.map(leaf, a) if i not in _STATIC else a
                 for i, a in enumerate(args))


def _finite_or_none(x: float) -> float | None:
    return x if np.isfinite(x) else None


def online_return(mean_return: Any, episodes: Any) -> float:
    """The mean return of a generation's learning episodes, each episode counted
    once (Whiteson & Stone's on-line performance): ``mean_return [P]`` and
    ``episodes [P]`` per individual; NaN when no episode finished."""
    n = np.asarray(episodes, np.float64)
    total = n.sum()
    if total == 0:
        return float("nan")
    return float((np.asarray(mean_return, np.float64) * n).sum() / total)


def _tell_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """The NEAT metrics of a ``metrics.jsonl`` line (none in a solving generation)."""
    keep = ("species", "threshold", "mean_hidden_nodes", "mean_enabled_connections",
            "best_hidden_nodes", "best_enabled_connections", "skipped_add_node",
            "skipped_add_connection", "species_overflow", "nonfinite_fitness")
    return {k: metrics[k].item() for k in keep if k in metrics}


def _add_totals(totals: dict[str, Any], res: NQ.GenerationResult,
                test: dict[str, Any] | None) -> dict[str, Any]:
    """The run totals after generation ``res``, as int64 numpy scalars."""
    c = jax.device_get(res.counts)
    add = {"env_steps": c.env_steps, "episodes": c.episodes,
           "lane_steps": c.lane_steps, "nan_episodes": c.nan_episodes,
           "greedy_episodes": test["episodes"] if test else 0,
           "greedy_env_steps": test["env_steps"] if test else 0}
    return {k: np.asarray(int(totals[k]) + int(add[k]), np.int64) for k in _TOTALS}


class NeatQExperiment:
    """A NEAT+Q experiment: its config schema and how to build its task.

    ``make_setup(cfg) -> TaskSetup`` builds the task from a resolved config (and
    raises ConfigError on values it cannot use); ``defaults`` are the ``[neat]``
    defaults besides the sizes the task fixes.
    """

    resumable = True

    def __init__(self, name: str, schema: C.Schema,
                 make_setup: Callable[[C.Config], TaskSetup]):
        self.name, self.schema, self.make_setup = name, schema, make_setup

    def setup(self, cfg: C.Config) -> tuple[TaskSetup, G.NeatParams]:
        """The task and the NEAT parameters of a resolved config."""
        setup = self.make_setup(cfg)
        spec = base.episode_spec(setup.task, setup.params)
        neat = sections.neat_params(cfg["neat"], spec.n_obs, spec.num_actions)
        return setup, neat

    def validate(self, cfg: C.Config) -> None:
        """Every check that needs the task, before a run directory is written."""
        setup, neat = self.setup(cfg)
        spec = base.episode_spec(setup.task, setup.params)
        sections.validate_engine(cfg, neat.pop_size, spec.has_success)
        resources.check_neatq(cfg, neat, spec, engine_config(cfg))
        scaled_starts(setup.perturbed, cfg["neatq"]["greedy_perturbed_scale"])
        bounds = (len(setup.scaling.low), len(setup.scaling.high))
        if setup.scaling.mode == "clip" and bounds != (spec.n_obs, spec.n_obs):
            raise C.ConfigError(
                f"observation.low/high: the task's observations have {spec.n_obs} "
                f"entries, the config gives {len(setup.scaling.low)} and "
                f"{len(setup.scaling.high)} bounds")

    def program(self, cfg: C.Config, run: RunDir, progress: Any = None
                ) -> NeatQProgram:
        """The training program of a validated config."""
        setup, neat = self.setup(cfg)
        return NeatQProgram(cfg, run, setup, neat, progress)

    def evaluate(self, run: RunDir, cfg: C.Config, perturb: int, scale: float = 1.0
                 ) -> dict[str, Any]:
        """``neatq evaluate``: judge the run's saved network frozen (writes
        nothing); its perturbed starts at ``scale`` × the task's perturbation."""
        data = artefacts.read_network(run)
        program = self.program(cfg, run)
        genome = artefacts.genome_of(data, program.neat, run)
        stats = artefacts.stats_of(data, program.spec.n_obs)
        out = artefacts.judge_network(genome, program, stats, None, perturb,
                                      scaled_starts(program.setup.perturbed, scale))
        return {"task": cfg["task"], "network": data.get("kind", "solution"), **out}

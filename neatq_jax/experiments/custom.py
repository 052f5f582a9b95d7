"""NEAT+Q on tasks from outside the thesis: gymnax environments and a user's own.

- ``task = "gymnax:NAME"``: a registered gymnax environment (``pip install
  "neatq-jax[gymnax]"``). Discrete action spaces are used as they are; a
  continuous (Box) one needs ``[env] action_bins = K``, which offers K evenly
  spaced values per action dimension (every combination is one action).
- ``task = "package.module:attribute"``: an object (or a zero-argument class or
  factory that returns one) following :mod:`neatq_jax.tasks.base`'s protocol,
  imported with the current directory on ``sys.path`` (as ``python -m`` does).

``[env]`` overrides the task's default params field by field (scalar fields of a
dataclass params only). ``[observation]`` picks the input scaling (default: the
observation space's finite bounds where the task has one).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import itertools
import os
import sys
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax.experiments import sections
from neatq_jax.experiments.neatq_program import NeatQExperiment, Scoring, TaskSetup
from neatq_jax.neatq.observe import ObsScaling
from neatq_jax.tasks import base

MAX_ACTIONS = 64  # discretised continuous actions: every combination is one
# Default success returns of gymnax environments: Gym's reward thresholds, and
# CartPole's whole 500 steps. Others need [neatq] target_return.
TARGET_RETURNS = {"gymnax:CartPole-v1": 500.0, "gymnax:Acrobot-v1": -100.0,
                  "gymnax:MountainCar-v0": -110.0}
HUGE = 1e30  # bounds beyond this count as infinite (gymnax uses float32 max)
# gymnax names no observation or action; the figures, trajectory.csv and the
# network drawing use Gym's names for the classic-control tasks (in gymnax's order).
GYMNAX_NAMES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "gymnax:CartPole-v1": (("cart x", "cart velocity", "pole angle",
                            "pole angular velocity"), ("push left", "push right")),
    "gymnax:Acrobot-v1": (("cos theta1", "sin theta1", "cos theta2", "sin theta2",
                           "dtheta1", "dtheta2"),
                          ("torque -1", "torque 0", "torque +1")),
    "gymnax:MountainCar-v0": (("position", "velocity"),
                              ("push left", "no push", "push right")),
    "gymnax:MountainCarContinuous-v0": (("position", "velocity"), ()),
    "gymnax:Pendulum-v1": (("cos theta", "sin theta", "dtheta"), ()),
}


@dataclasses.dataclass(frozen=True, eq=False)
class WrappedTask(base.Task):
    """A foreign task under the protocol: equal (as a jit static argument) to any
    other wrapper of the same ``key``, the task string and action grid."""

    key: str
    inner: Any
    grid: tuple[tuple[float, ...], ...] = ()  # continuous actions, one per index

    def __hash__(self) -> int:
        return hash((self.key, self.grid))

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, WrappedTask) and (self.key, self.grid)
                == (other.key, other.grid))

    @property
    def name(self) -> str:
        """The config's task string (``gymnax:NAME`` or ``module:attribute``)."""
        return self.key

    @property
    def num_actions(self) -> int:  # type: ignore[override]
        """The action grid's size for continuous actions, else the task's own."""
        return len(self.grid) if self.grid else int(self.inner.num_actions)

    @property
    def default_params(self) -> Any:
        """The wrapped task's default params pytree."""
        return self.inner.default_params

    @property
    def observation_names(self) -> tuple[str, ...]:  # type: ignore[override]
        """The task's own names, else known gymnax ones, else none."""
        own = tuple(getattr(self.inner, "observation_names", ()))
        return own or GYMNAX_NAMES.get(self.key, ((), ()))[0]

    @property
    def action_names(self) -> tuple[str, ...]:  # type: ignore[override]
        """The grid's values, the task's own names, known gymnax ones, or none."""
        if self.grid:
            return tuple(" ".join(f"{v:+.3g}" for v in a) for a in self.grid)
        own = tuple(getattr(self.inner, "action_names", ()))
        return own or GYMNAX_NAMES.get(self.key, ((), ()))[1]

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """The wrapped task's reset: ``(obs [n_obs], state)``."""
        with _foreign():
            return self.inner.reset_env(key, params)

    def step_env(self, key: jax.Array, state: Any, action: jax.Array,
                 params: Any) -> tuple:
        """The wrapped task's step on the action index (mapped through the grid
        for continuous actions): ``(obs, state, reward, done, info)``."""
        if self.grid:
            action = jnp.asarray(self.grid, jnp.float32)[action]
        with _foreign():
            return self.inner.step_env(key, state, action, params)

    def is_truncated(self, state: Any, params: Any) -> jax.Array:
        """The task's own time limit, else gymnax's ``max_steps_in_episode``."""
        method = getattr(self.inner, "is_truncated", None)
        with _foreign():
            if callable(method):
                return method(state, params)
            return state.time >= params.max_steps_in_episode

    def max_steps(self, params: Any) -> int:
        """Steps of the longest episode (:func:`base.max_steps`)."""
        return base.max_steps(self.inner, params)


@contextlib.contextmanager
def _foreign() -> Iterator[None]:
    """JAX's standard promotion rules for foreign code (gymnax, a user's task),
    whatever the caller set (the package's own tests run strict)."""
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        yield


def _load_gymnax(name: str) -> tuple[Any, Any]:
    """A gymnax environment and its default params, or a one-line error."""
    try:
        import gymnax
    except ImportError:
        raise C.ConfigError(
            f"task: {('gymnax:' + name)!r} needs gymnax, which is not installed; "
            'pip install "neatq-jax[gymnax]"') from None
    known = list(gymnax.registered_envs)
    if name not in known:
        raise C.ConfigError(f"task: unknown gymnax environment {name!r}"
                            f"{C.did_you_mean(name, known)}; registered: "
                            + ", ".join(known[:8]) + ", ...")
    return gymnax.make(name)


def _load_user(spec: str) -> Any:
    """The task object named ``package.module:attribute``, or a one-line error."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise C.ConfigError(f"task: {spec!r} is not package.module:attribute")
    # As `python -m` does: modules in the current directory are importable.
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # a user's module may fail in any way
        where = ""  # where a missing module of the spec itself was looked for
        missing = err.name if isinstance(err, ModuleNotFoundError) else None
        if missing and f"{module_name}.".startswith(f"{missing}."):
            where = ("; it is looked up in the installed packages and the current "
                     f"directory, {os.getcwd()}")
        raise C.ConfigError(f"task: cannot import {module_name!r} "
                            f"({type(err).__name__}: {err}){where}") from None
    obj = getattr(module, attr, None)
    if obj is None:
        raise C.ConfigError(f"task: module {module_name!r} has no {attr!r}")
    # A class is checked before it is built; a factory function after.
    missing = base.missing_methods(obj)
    if (isinstance(obj, type) and not missing) or (
            not isinstance(obj, type) and callable(obj) and missing):
        try:
            obj = obj()
        except Exception as err:
            raise C.ConfigError(f"task: {spec} could not be built ({err})") from None
        missing = base.missing_methods(obj)
    if missing:
        raise C.ConfigError(f"task: {spec} does not follow the task protocol "
                            f"(neatq_jax.tasks.base): it lacks {', '.join(missing)}")
    return obj


def _action_space(env: Any, params: Any) -> Any:
    """The task's action space, or None if it has none."""
    return env.action_space(params) if hasattr(env, "action_space") else None


def _action_grid(env: Any, params: Any, bins: int, key: str) -> tuple:
    """The discretised actions of a continuous action space (empty if discrete)."""
    space = _action_space(env, params)
    low = getattr(space, "low", None)
    if space is None or low is None:
        if bins:
            raise C.ConfigError("env.action_bins: the task's actions are discrete")
        return ()
    if not bins:
        raise C.ConfigError(f"task: {key} has continuous actions; set "
                            "[env] action_bins = K to offer K values per dimension")
    low = np.broadcast_to(np.asarray(space.low, np.float64), space.shape).ravel()
    high = np.broadcast_to(np.asarray(space.high, np.float64), space.shape).ravel()
    axes = [np.linspace(lo, hi, bins) for lo, hi in zip(low, high, strict=True)]
    grid = tuple(tuple(float(v) for v in combo) for combo in itertools.product(*axes))
    if len(grid) > MAX_ACTIONS:
        raise C.ConfigError(f"env.action_bins: {bins} per dimension make {len(grid)} "
                            f"actions; at most {MAX_ACTIONS}")
    return grid


def _param_fields(params: Any) -> dict[str, C.Field]:
    """``[env]`` fields: the scalar fields of a dataclass params."""
    fields = {"action_bins": C.integer(0, "continuous actions: values per dimension "
                                          "(0: the actions must be discrete)", lo=0)}
    if not dataclasses.is_dataclass(params):
        return fields
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if isinstance(value, bool):
            fields[f.name] = C.boolean(value, "task parameter")
        elif isinstance(value, int):
            fields[f.name] = C.integer(value, "task parameter")
        elif isinstance(value, float):
            fields[f.name] = C.real(value, "task parameter")
    return fields


def _space_bounds(env: Any, params: Any, n_obs: int) -> tuple[tuple, tuple]:
    """The observation space's bounds per entry (inf where unbounded or unknown)."""
    space = env.observation_space(params) if hasattr(env, "observation_space") else None
    inf = (float("inf"),) * n_obs
    if space is None or getattr(space, "low", None) is None:
        return tuple(-x for x in inf), inf
    low = np.broadcast_to(np.asarray(space.low, np.float64), space.shape).ravel()
    high = np.broadcast_to(np.asarray(space.high, np.float64), space.shape).ravel()
    low = np.where(np.abs(low) < HUGE, low, -np.inf)
    high = np.where(np.abs(high) < HUGE, high, np.inf)
    return tuple(map(float, low)), tuple(map(float, high))


class ForeignTask:
    """A gymnax or user task: loaded once, with the schema its params imply."""

    def __init__(self, key: str):
        self.key = key
        if key.startswith("gymnax:"):
            self.env, params = _load_gymnax(key.partition(":")[2])
        else:
            self.env = _load_user(key)
            params = self.env.default_params
        self.params = params
        # Continuous actions get their grid from the config; one value probes.
        low = getattr(_action_space(self.env, params), "low", None)
        probe_grid = () if low is None else (tuple(np.ravel(low).astype(float)),)
        probe = WrappedTask(key, self.env, probe_grid)
        try:
            spec = base.episode_spec(probe, params)
        except Exception as err:  # the user's functions failed to trace
            raise C.ConfigError(f"task: {key} does not run under jax.eval_shape "
                                f"({type(err).__name__}: {err})") from None
        self.n_obs = spec.n_obs
        self.has_bounds = hasattr(self.env, "observation_space")
        self.schema = self._schema(spec)

    def _schema(self, spec: base.EpisodeSpec) -> C.Schema:
        defaults = G.NeatParams(n_inputs=spec.n_obs, n_outputs=spec.num_actions,
                                pop_size=150, n_max=spec.n_obs + 1 + spec.num_actions,
                                c_max=(spec.n_obs + 1) * spec.num_actions)
        return {
            C.TOP: sections.top_fields(self.key),
            "env": _param_fields(self.params),
            "observation": sections.observation_section(
                "bounds" if self.has_bounds else "none"),
            "neat": sections.neat_section(defaults, auto_sizes=True),
            "neatq": sections.neatq_section(
                5, 0, success="greedy", fitness="shift",
                target_return=TARGET_RETURNS.get(self.key)),
            "quirks": sections.quirks_section(),
            "checkpoint": sections.checkpoint_section(),
        }

    def setup(self, cfg: C.Config) -> TaskSetup:
        """The wrapped task, its params with ``[env]`` applied, and its scaling."""
        env_cfg = dict(cfg["env"])
        bins = env_cfg.pop("action_bins")
        params = self.params
        if env_cfg:
            params = dataclasses.replace(params, **env_cfg)
        task = WrappedTask(self.key, self.env, _action_grid(self.env, params, bins,
                                                            self.key))
        obs = cfg["observation"]
        if obs["scaling"] == "bounds":
            low, high = _space_bounds(self.env, params, self.n_obs)
        else:
            low, high = tuple(obs["low"]), tuple(obs["high"])
        scaling = ObsScaling(obs["scaling"], low, high, obs["clip"])
        scoring = Scoring(base.episode_spec(task, params).trace_fields, 1.0,
                          lambda rows: {})
        return TaskSetup(task, params, scaling, scoring, params, params, {})


def experiment(key: str) -> NeatQExperiment:
    """The NEAT+Q experiment of a ``gymnax:NAME`` or ``module:attr`` task."""
    foreign = ForeignTask(key)
    return NeatQExperiment(key, foreign.schema, foreign.setup)

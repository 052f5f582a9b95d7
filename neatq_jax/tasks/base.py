"""The task protocol: gymnax's functional environment API (gymnax 1.1).

A task is a stateless object of pure functions; everything that changes lives in an
explicit ``state`` pytree and everything that configures it in a ``params`` pytree:

- ``default_params``: the parameters (a pytree; leaves are traced by the engine,
  static dataclass fields are not);
- ``reset_env(key, params) -> (obs, state)``;
- ``step_env(key, state, action, params) -> (obs, state, reward, terminated,
  info)``: one transition, without the time limit and without auto-reset;
- ``is_truncated(state, params) -> bool``: the time limit;
- ``num_actions``: actions are the integers ``0 .. num_actions - 1``.

Optional, used when present:

- ``max_steps(params) -> int``: a static bound on an episode's length (default:
  ``params.max_steps_in_episode``, gymnax's name);
- ``info["success"]``: the task's own success test, read at every step; without
  it an episode succeeds when it ends with a return of at least
  ``[neatq] target_return``;
- ``trace(state, info) -> [F]`` with ``trace_fields`` (F names): what a recorded
  episode keeps per step; without it, the observation.

Rewards may be negative. A gymnax ``Environment`` already follows this protocol.
:class:`Task` is the base class of the package's own tasks: it writes ``reset``
and ``step`` (with auto-reset) once, as gymnax's base class does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

REQUIRED = ("default_params", "reset_env", "step_env", "num_actions")

Transition = tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict[str, Any]]


class Task:
    """Base class: subclasses implement ``reset_env``, ``step_env``,
    ``default_params``, ``num_actions`` and ``max_steps``."""

    num_actions: int = 0
    trace_fields: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    observation_names: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The task's name in reports."""
        return type(self).__name__

    @property
    def default_params(self) -> Any:
        """Default parameters (a pytree)."""
        raise NotImplementedError

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """Start an episode: ``(obs, state)``."""
        raise NotImplementedError

    def step_env(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, Any]]:
        """One transition without time limit or reset: ``(obs, state, reward,
        terminated, info)``."""
        raise NotImplementedError

    def max_steps(self, params: Any) -> int:
        """Static bound on the steps of one episode."""
        return int(params.max_steps_in_episode)

    def is_truncated(self, state: Any, params: Any) -> jax.Array:
        """The time limit: ``state.time >= params.max_steps_in_episode``."""
        return state.time >= params.max_steps_in_episode

    def reset(self, key: jax.Array, params: Any = None) -> tuple[jax.Array, Any]:
        """Start an episode (``params`` defaults to :attr:`default_params`)."""
        return self.reset_env(key, self.default_params if params is None else params)

    def step(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any = None
    ) -> Transition:
        """One step; a finished episode is replaced by a fresh ``reset_env``.

        Returns ``(obs, state, reward, terminated, truncated, info)``; reward, flags
        and info describe the step taken, ``info["final_observation"]`` its
        observation before the reset.
        """
        params = self.default_params if params is None else params
        key_step, key_reset = jax.random.split(key)
        obs, new_state, reward, terminated, truncated, info = transition(
            self, key_step, state, action, params
        )
        reset_obs, reset_state = self.reset_env(key_reset, params)
        done = terminated | truncated
        # A reset follows the params' dtype (or is a Python number), a running
        # state the caller's: the running state's dtype wins.
        new_state = jax.tree.map(
            lambda r, s: jnp.where(done, jnp.asarray(r, jnp.asarray(s).dtype), s),
            reset_state, new_state,
        )
        info = {**info, "final_observation": obs}
        obs = jnp.where(done, flat_obs(reset_obs).astype(obs.dtype), obs)
        return obs, new_state, reward, terminated, truncated, info



class ModuleTask(Task):
    """A task whose params are fixed when it is built (``self.params``, static)
    and whose dynamics are module functions: :attr:`reset_fn` ``(key, params) ->
    (obs, state)``, :attr:`advance_fn` ``(state, action, params) -> 6-tuple`` (no
    key: deterministic) and :attr:`trace_fn` ``(state, info) -> [F]``. The state
    counts its steps in ``state.step``; ``params.max_steps`` is the time limit."""

    params: Any = None
    reset_fn: Callable = staticmethod(lambda key, params: NotImplemented)
    advance_fn: Callable = staticmethod(lambda state, action, params: NotImplemented)
    trace_fn: Callable = staticmethod(lambda state, info: NotImplemented)

    @property
    def default_params(self) -> Any:
        """The params this task was built with."""
        return self.params

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """:attr:`reset_fn`."""
        return self.reset_fn(key, params)

    def step_env(self, key, state, action, params):
        """:attr:`advance_fn` without the truncation flag (the key is unused)."""
        obs, state, reward, terminated, _, info = self.advance_fn(state, action, params)
        return obs, state, reward, terminated, info

    def is_truncated(self, state: Any, params: Any) -> jax.Array:
        """The time limit: ``state.step >= params.max_steps``."""
        return state.step >= params.max_steps

    def max_steps(self, params: Any) -> int:
        """``params.max_steps``."""
        return params.max_steps

    def trace(self, state: Any, info: dict[str, jax.Array]) -> jax.Array:
        """:attr:`trace_fn`."""
        return self.trace_fn(state, info)

def transition(
    task: Any, key: jax.Array, state: Any, action: jax.Array, params: Any
) -> Transition:
    """``step_env`` plus the time limit, without auto-reset (what the engine runs).

    Returns ``(obs [n_obs], state, reward, terminated, truncated, info)``; the
    observation is flattened to a vector and flags are bools.
    """
    obs, state, reward, terminated, info = task.step_env(key, state, action, params)
    truncated = jnp.asarray(task.is_truncated(state, params), jnp.bool_)
    terminated = jnp.asarray(terminated, jnp.bool_)
    return flat_obs(obs), state, jnp.asarray(reward), terminated, truncated, info


def reset(task: Any, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
    """``reset_env`` with the observation flattened to a vector."""
    obs, state = task.reset_env(key, params)
    return flat_obs(obs), state


def flat_obs(obs: Any) -> jax.Array:
    """An observation pytree as one float vector ``[n_obs]``."""
    leaves = [jnp.ravel(x) for x in jax.tree.leaves(obs)]
    flat = leaves[0] if len(leaves) == 1 else jnp.concatenate(leaves)
    dtype = flat.dtype if jnp.issubdtype(flat.dtype, jnp.floating) else jnp.float32
    return flat.astype(dtype)


def max_steps(task: Any, params: Any) -> int:
    """The task's static episode bound, as a Python int."""
    method = getattr(task, "max_steps", None)
    if callable(method):
        return int(method(params))
    return int(params.max_steps_in_episode)


class EpisodeSpec(NamedTuple):
    """The static facts about a task that fix the engine's array shapes."""

    n_obs: int  # observation entries
    num_actions: int
    max_steps: int  # longest episode
    trace_fields: tuple[str, ...]  # columns of a recorded step, action and reward last
    has_success: bool  # the task reports info["success"]
    has_trace: bool  # the task defines trace(state, info)


def episode_spec(task: Any, params: Any) -> EpisodeSpec:
    """Shapes of a task's observation, trace and episode, traced abstractly."""
    key = jax.random.key(0)
    obs, state = jax.eval_shape(lambda k: reset(task, k, params), key)
    out = jax.eval_shape(
        lambda k, s: transition(task, k, s, jnp.int32(0), params), key, state
    )
    info = out[-1]
    has_trace = callable(getattr(task, "trace", None))
    if has_trace:
        fields = tuple(getattr(task, "trace_fields", ()))
        width = jax.eval_shape(task.trace, out[1], info).shape[-1]
        if len(fields) != width:
            fields = tuple(f"trace_{i}" for i in range(width))
    else:
        names = tuple(getattr(task, "observation_names", ()))
        fields = names if len(names) == obs.shape[0] else tuple(
            f"obs_{i}" for i in range(obs.shape[0])
        )
    return EpisodeSpec(
        n_obs=int(obs.shape[0]),
        num_actions=int(task.num_actions),
        max_steps=max_steps(task, params),
        trace_fields=(*fields, "action", "reward"),
        has_success=isinstance(info, dict) and "success" in info,
        has_trace=has_trace,
    )


def trace_row(
    task: Any,
    spec: EpisodeSpec,
    state: Any,
    info: dict[str, Any],
    obs: jax.Array,
    action: jax.Array,
    reward: jax.Array,
) -> jax.Array:
    """One recorded step ``[F]`` (float32): the task's trace, or the observation,
    then the action and the reward."""
    head = task.trace(state, info) if spec.has_trace else obs
    tail = jnp.stack([action.astype(jnp.float32), reward.astype(jnp.float32)])
    return jnp.concatenate([head.astype(jnp.float32), tail])


def missing_methods(obj: Any) -> list[str]:
    """The protocol members ``obj`` lacks (empty when it follows the protocol)."""
    missing = [name for name in REQUIRED if not hasattr(obj, name)]
    for name in ("reset_env", "step_env"):
        if name not in missing and not callable(getattr(obj, name)):
            missing.append(name)
    return missing


def static_dataclass(cls: type) -> type:
    """Register a frozen dataclass as a pytree with every field static (no leaves).

    The package's own task params use it: they are then compile-time constants,
    exactly as when they were closed over, and a change recompiles.
    """
    names = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=[], meta_fields=names)


def as_numpy(tree: Any) -> Any:
    """A pytree's leaves as numpy arrays (host memory)."""
    return jax.tree.map(np.asarray, tree)

"""Pendulum swing-up and balance as a task (SPEC §1, §2, §5; :mod:`.base` protocol).

:class:`PendulumTask` follows the gymnax protocol of :mod:`neatq_jax.tasks.base`;
the module-level :func:`reset_state` and :func:`advance` are the same dynamics as
plain functions, which the tabular learner calls directly. Actions are 0: +Tmax,
1: 0, 2: −Tmax (the listings' actions 1, 2, 3). Two reward/start variants cover
the thesis' two pendulum experiments:

- ``"tabular"`` (C++ listing, ch. 3): R = −cos θ, a random start angle, and the
  terminal step (|θ| > 2π) is punished with R = −(20 − t);
- ``"neatq"`` (ch. 4, eq 4.6): R = (1 − cos θ)·Δt ≥ 0 and a start at rest hanging
  down; the terminal step keeps its ordinary reward.

The observation is ``[2]``: the angle wrapped to [−π, π] and the velocity clipped
to [−8, 8], both scaled to [−1, 1] (SPEC §5).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.physics import pendulum as phys
from neatq_jax.tasks import base

ACTION_SIGNS = (1.0, 0.0, -1.0)  # torque = sign · max_torque
NUM_ACTIONS = 3
ZERO_TORQUE_ACTION = 1
VELOCITY_BOUND = 8.0
UPRIGHT_COS = math.cos(math.pi / 6.0)  # within ±30° of upright: cos θ ≤ −cos 30°
# The listing's start grid edge: angles start uniform in [−π+π/45, π−π/45).
START_HALF_RANGE = math.pi - math.pi / 45.0


@base.static_dataclass
@dataclasses.dataclass(frozen=True)
class EnvParams:
    """Task parameters; build with :func:`make_params` so Δt and step counts agree.

    Every field is static (compile-time constants; a pytree without leaves).
    ``start_noise`` is ``(angle, velocity)``: half-widths of a uniform start
    perturbation around rest for the ``"neatq"`` variant, (0, 0) as the thesis.
    """

    physics: phys.PendulumParams = phys.PendulumParams()
    dt: float = phys.decision_dt(phys.PendulumParams())
    episode_seconds: float = 20.0
    goal_seconds: float = 10.0  # success: this long in a row within ±30° of upright
    variant: str = "neatq"  # "tabular" | "neatq"
    max_steps: int = 309  # decision steps 1 .. int(T/Δt) − 1 (listing)
    goal_steps: int = 156
    start_noise: tuple[float, float] = (0.0, 0.0)


class EnvState(NamedTuple):
    """Pendulum task state; every field is a scalar array."""

    theta: jax.Array
    theta_dot: jax.Array
    step: jax.Array  # decision steps taken this episode (int32)
    upright_steps: jax.Array  # consecutive steps within ±30° of upright (int32)


def make_params(
    physics: phys.PendulumParams | None = None,
    *,
    variant: str = "neatq",
    episode_seconds: float = 20.0,
    goal_seconds: float = 10.0,
    start_noise: tuple[float, float] = (0.0, 0.0),
) -> EnvParams:
    """Task params with Δt = Tp/36 and the listing's step counts from ``physics``."""
    physics = physics or phys.PendulumParams()
    if variant not in ("tabular", "neatq"):
        raise ValueError(f"variant must be 'tabular' or 'neatq', got {variant!r}")
    dt = phys.decision_dt(physics)
    return EnvParams(
        physics=physics,
        dt=dt,
        episode_seconds=episode_seconds,
        goal_seconds=goal_seconds,
        variant=variant,
        max_steps=int(episode_seconds / dt) - 1,
        goal_steps=math.ceil(goal_seconds / dt - 1e-9),
        start_noise=(float(start_noise[0]), float(start_noise[1])),
    )


def torque_of(action: jax.Array, params: EnvParams) -> jax.Array:
    """Pivot torque [N m] of an integer ``action`` in {0, 1, 2}."""
    signs = jnp.asarray(ACTION_SIGNS, dtype=jnp.float32)
    return signs[action] * params.physics.max_torque


def wrap_angle(theta: jax.Array) -> jax.Array:
    """Wrap an angle to (−π, π] with atan2(sin, cos), as the listings do."""
    return jnp.arctan2(jnp.sin(theta), jnp.cos(theta))


def observation(state: EnvState) -> jax.Array:
    """Network inputs ``[..., 2]``: wrapped angle / π and clipped velocity / 8."""
    angle = wrap_angle(state.theta) / math.pi
    velocity = (
        jnp.clip(state.theta_dot, -VELOCITY_BOUND, VELOCITY_BOUND) / VELOCITY_BOUND
    )
    return jnp.stack([angle, velocity], axis=-1)


def reset_state(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """Start an episode: random angle for ``"tabular"``, at rest for ``"neatq"``
    (perturbed by ``params.start_noise``)."""
    theta_dot = jnp.zeros((), jnp.float32)
    if params.variant == "tabular":
        theta = jax.random.uniform(
            key, (), jnp.float32, -START_HALF_RANGE, START_HALF_RANGE
        )
    elif params.start_noise != (0.0, 0.0):
        noise = jax.random.uniform(key, (2,), jnp.float32, -1.0, 1.0)
        theta = noise[0] * params.start_noise[0]
        theta_dot = noise[1] * params.start_noise[1]
    else:
        theta = jnp.zeros((), jnp.float32)
    state = EnvState(
        theta=theta,
        theta_dot=theta_dot,
        step=jnp.zeros((), jnp.int32),
        upright_steps=jnp.zeros((), jnp.int32),
    )
    return observation(state), state


def advance(
    state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
    """One decision step without auto-reset, in the listings' order: ``(obs,
    state, reward, terminated, truncated, info)``."""
    torque = torque_of(action, params)
    x = phys.rk4_step(
        jnp.stack([state.theta, state.theta_dot], axis=-1),
        torque,
        params.dt,
        params.physics,
    )
    theta, theta_dot = x[..., 0], x[..., 1]
    step = state.step + 1
    terminated = jnp.abs(theta) > 2.0 * math.pi
    cos = jnp.cos(theta)
    if params.variant == "tabular":
        elapsed = step.astype(jnp.float32) * params.dt
        reward = jnp.where(terminated, -(params.episode_seconds - elapsed), -cos)
    else:
        reward = (1.0 - cos) * params.dt
    upright = cos <= -UPRIGHT_COS
    upright_steps = jnp.where(upright, state.upright_steps + 1, 0)
    truncated = (step >= params.max_steps) & ~terminated
    new_state = EnvState(theta, theta_dot, step, upright_steps)
    info = {
        "torque": torque,
        "success": upright_steps >= params.goal_steps,
        "upright": upright,
    }
    return observation(new_state), new_state, reward, terminated, truncated, info


def rollout_metrics(
    theta: np.ndarray, torque: np.ndarray, dt: float, goal_seconds: float = 10.0
) -> dict[str, Any]:
    """Thesis metrics of a greedy rollout from per-step ``theta``, ``torque`` [T].

    - ``success``: ``goal_seconds`` in a row within ±30° of upright;
    - ``zero_torque_fraction``: fraction of steps that applied zero torque;
    - ``oscillation_centre_rad``: mean (unwrapped) angle over the last 5 s, the
      "final value";
    - ``settling_time_s``: the 5 % settling time, after which θ stays within
      5 % of the final value to the end (None if it never settles);
    - ``first_reach_5pct_s``: the first time θ comes within 5 % of the final value.
    """
    theta = np.asarray(theta, np.float64)
    torque = np.asarray(torque, np.float64)
    t = dt * np.arange(1, theta.size + 1)
    upright = np.cos(theta) <= -UPRIGHT_COS
    run = best = 0
    for flag in upright:  # host-side, once per evaluation: T ≈ 300
        run = run + 1 if flag else 0
        best = max(best, run)
    tail = max(1, int(round(5.0 / dt)))
    centre = float(theta[-tail:].mean())
    inside = np.abs(theta - centre) <= 0.05 * abs(centre)
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == theta.size - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    first = np.flatnonzero(inside)
    return {
        "success": bool(best * dt >= goal_seconds - 1e-9),
        "longest_upright_s": float(best * dt),
        "zero_torque_fraction": float(np.mean(torque == 0.0)),
        "oscillation_centre_rad": centre,
        "settling_time_s": settling,
        "first_reach_5pct_s": float(t[first[0]]) if first.size else None,
    }


TRACE_FIELDS = ("theta", "theta_dot", "torque")


def trace(state: EnvState, info: dict[str, jax.Array]) -> jax.Array:
    """One trajectory row ``[3]`` after a step: θ, θ̇ and the applied torque."""
    return jnp.stack([state.theta, state.theta_dot, info["torque"]], axis=-1)


@dataclasses.dataclass(frozen=True)
class PendulumTask(base.ModuleTask):
    """The pendulum as a :class:`~neatq_jax.tasks.base.Task` (its params static)."""

    params: EnvParams = EnvParams()
    num_actions = NUM_ACTIONS
    trace_fields = TRACE_FIELDS
    action_names = ("+Tmax", "0", "-Tmax")
    observation_names = ("angle/pi", "velocity/8")

    reset_fn = staticmethod(reset_state)
    advance_fn = staticmethod(advance)
    trace_fn = staticmethod(trace)

    @property
    def name(self) -> str:
        """``pendulum``."""
        return "pendulum"

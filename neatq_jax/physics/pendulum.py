"""Under-driven pendulum: a slender rod on a torque-driven pivot (§3.2.1, eq 3.3).

Pure functions, no RL. ``state`` is ``[2] = [θ, θ̇]`` with θ = 0 hanging down and
θ = π upright; the rod's inertia about the pivot is ``m L² / 3`` and its centre of
mass sits ``d L`` from the pivot, so

    θ̈ = 3 (T − m g L d sin θ) / (m L²).

The decision step is Δt = Tp / 36 with Tp = 2π / ω and ω = √(3 g d / L) (eq 3.4–3.5);
one RK4 step is taken per decision.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PendulumParams:
    """Physical constants; defaults are the thesis text (Fig 3.1)."""

    mass: float = 10.0  # m [kg]
    length: float = 2.0  # L [m]
    com_fraction: float = 0.5  # d: COM at d·L from the pivot
    gravity: float = 9.81  # g [m/s²]
    max_torque: float = 20.0  # actions are +max, 0, −max [N m]


def angular_frequency(params: PendulumParams) -> float:
    """Small-angle angular frequency ω = √(3 g d / L) [rad/s] (eq 3.5)."""
    return math.sqrt(3.0 * params.gravity * params.com_fraction / params.length)


def small_angle_period(params: PendulumParams) -> float:
    """Small-angle period Tp = 2π / ω [s] (eq 3.4)."""
    return 2.0 * math.pi / angular_frequency(params)


def decision_dt(params: PendulumParams) -> float:
    """The decision (and RK4) step Δt = Tp / 36 [s]."""
    return small_angle_period(params) / 36.0


def _accel(theta: jax.Array, torque: jax.Array, params: PendulumParams) -> jax.Array:
    m, length, d, g = params.mass, params.length, params.com_fraction, params.gravity
    return 3.0 * (torque - m * g * length * d * jnp.sin(theta)) / (m * length**2)


def derivative(
    state: jax.Array, torque: jax.Array, params: PendulumParams
) -> jax.Array:
    """d[θ, θ̇]/dt for ``state`` [..., 2] under pivot ``torque`` [...] (eq 3.3)."""
    return jnp.stack([state[..., 1], _accel(state[..., 0], torque, params)], axis=-1)


def rk4_step(
    state: jax.Array, torque: jax.Array, dt: float | jax.Array, params: PendulumParams
) -> jax.Array:
    """One classical RK4 step of size ``dt`` with constant ``torque``; [..., 2].

    Written on the two scalar components so XLA fuses the whole step into one
    kernel; stacking per stage would split it into several on CPU.
    """
    th, om = state[..., 0], state[..., 1]
    a1 = _accel(th, torque, params)
    th2, om2 = th + 0.5 * dt * om, om + 0.5 * dt * a1
    a2 = _accel(th2, torque, params)
    th3, om3 = th + 0.5 * dt * om2, om + 0.5 * dt * a2
    a3 = _accel(th3, torque, params)
    th4, om4 = th + dt * om3, om + dt * a3
    a4 = _accel(th4, torque, params)
    new_th = th + (dt / 6.0) * (om + 2.0 * om2 + 2.0 * om3 + om4)
    new_om = om + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return jnp.stack([new_th, new_om], axis=-1)


def energy(state: jax.Array, params: PendulumParams) -> jax.Array:
    """Total mechanical energy [J] of ``state`` [...,2], zero potential at the pivot."""
    m, length, d, g = params.mass, params.length, params.com_fraction, params.gravity
    kinetic = 0.5 * (m * length**2 / 3.0) * state[..., 1] ** 2
    potential = -m * g * length * d * jnp.cos(state[..., 0])
    return kinetic + potential

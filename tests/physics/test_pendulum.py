"""Pendulum physics invariants, in float64."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neatq_jax.physics import pendulum as phys

TEXT = phys.PendulumParams()
LISTING = phys.PendulumParams(mass=15.0, length=1.5)


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def test_decision_dt_matches_spec():
    assert phys.angular_frequency(TEXT) == pytest.approx(2.71247, abs=1e-5)
    assert phys.small_angle_period(TEXT) == pytest.approx(2.31641, abs=1e-5)
    assert phys.decision_dt(TEXT) == pytest.approx(0.0643446, abs=1e-7)
    assert phys.decision_dt(LISTING) == pytest.approx(0.0557241, abs=1e-7)


def _simulate(state, dt, steps, params):
    step = jax.jit(lambda s: phys.rk4_step(s, jnp.float64(0.0), dt, params))
    return jax.lax.fori_loop(0, steps, lambda _, s: step(s), state)


@pytest.mark.parametrize("theta0", [0.5, 2.5])
def test_energy_conserved_without_torque(theta0):
    state = jnp.array([theta0, 0.0], jnp.float64)
    e0 = phys.energy(state, TEXT)
    dt = phys.decision_dt(TEXT)
    steps = int(20.0 / dt)
    drift = abs(float(phys.energy(_simulate(state, dt, steps, TEXT), TEXT) - e0))
    drift_half = abs(
        float(phys.energy(_simulate(state, dt / 2, 2 * steps, TEXT), TEXT) - e0)
    )
    scale = TEXT.mass * TEXT.gravity * TEXT.length * TEXT.com_fraction
    assert drift < 1e-3 * scale  # RK4 truncation only
    assert drift > 0.0
    # Fourth-order local error: halving dt shrinks the drift by ~2^4.
    assert drift / drift_half > 10.0


def test_small_angle_period_matches_tp():
    dt = 1e-3
    state = jnp.array([1e-3, 0.0], jnp.float64)
    steps = 5000
    traj = jax.lax.scan(
        lambda s, _: (phys.rk4_step(s, jnp.float64(0.0), dt, TEXT),) * 2,
        state,
        None,
        length=steps,
    )[1]
    theta = np.asarray(traj[:, 0])
    # Upward zero crossings, linearly interpolated.
    idx = np.flatnonzero((theta[:-1] < 0) & (theta[1:] >= 0))
    times = (idx + 1 + theta[idx] / (theta[idx] - theta[idx + 1])) * dt
    period = np.mean(np.diff(times))
    assert period == pytest.approx(phys.small_angle_period(TEXT), rel=1e-4)


class DerivativeTest(chex.TestCase):
    """The derivative is eq 3.3, jitted or not."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_derivative_is_eq_3_3(self):
        with jax.enable_x64(True):
            f = self.variant(lambda s, t: phys.derivative(s, t, TEXT))
            state = jnp.array([0.7, -1.2], jnp.float64)
            d = np.asarray(f(state, jnp.float64(20.0)))
        m, length, dd, g = 10.0, 2.0, 0.5, 9.81
        assert d[0] == pytest.approx(-1.2)
        expected = 3 * (20.0 - m * g * length * dd * math.sin(0.7)) / (m * length**2)
        assert d[1] == pytest.approx(expected)


def test_rk4_batched_shapes():
    states = jnp.zeros((5, 2), jnp.float64)
    out = phys.rk4_step(states, jnp.zeros((5,), jnp.float64), 0.01, TEXT)
    chex.assert_shape(out, (5, 2))

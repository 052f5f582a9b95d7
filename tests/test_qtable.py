"""Tabular Q-learning: binning, the update rule, the quirks and learning itself."""

import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _env import env_with_host_devices

from neatq_jax import qtable as Q
from neatq_jax.experiments import pendulum_qtable as exp
from neatq_jax.physics import pendulum as phys
from neatq_jax.tasks import pendulum as task

ENV = task.make_params(variant="tabular")


def listing_angle_bin(x: float, grid: np.ndarray) -> int:
    """The C++ listing's FindStateSpaceIndex, case 0, ported line by line."""
    s = len(grid)
    a = np.float32(math.atan2(math.sin(x), math.cos(x)))
    if a > grid[s - 1]:
        i = s + 1
    else:
        i = 1
        while i - 1 < s and grid[i - 1] <= a:
            i += 1
    return s - 1 if i % s < 1 else (i % s) - 1


def listing_velocity_bin(v: float, grid: np.ndarray) -> int:
    """The C++ listing's FindStateSpaceIndex, case 1, ported line by line."""
    s = len(grid)
    v = np.float32(v)
    if v >= grid[s - 1]:
        return s
    i = 1
    while grid[i - 1] < v:
        i += 1
    return i - 1


def test_angle_bins_match_listing_and_spec():
    grid = Q.angle_grid()
    assert grid[0] == pytest.approx(-math.pi + math.pi / 45, abs=1e-6)
    assert grid[-1] == pytest.approx(math.pi - math.pi / 45, abs=1e-6)
    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [
            rng.uniform(-3 * math.pi, 3 * math.pi, 3000),
            grid.astype(np.float64),  # exact edges: bin k starts at S_{k-1}
            np.nextafter(grid, -np.inf).astype(np.float64),
            [math.pi, -math.pi, 0.0, math.pi - math.pi / 90, -math.pi + math.pi / 90],
        ]
    ).astype(np.float32)
    got = np.asarray(Q.angle_bin(jnp.asarray(xs)))
    # The reference wraps the float32 input exactly as the JAX code does.
    wrapped = np.asarray(task.wrap_angle(jnp.asarray(xs)))
    want = np.array([listing_angle_bin(float(a), grid) for a in wrapped])
    np.testing.assert_array_equal(got, want)
    # SPEC §2: bin k in 1..59 is [S_{k-1}, S_k); bin 0 is the gap |a| >= π − π/45.
    edges = np.asarray(Q.wrapped_angle_bin(jnp.asarray(grid[:-1])))
    np.testing.assert_array_equal(edges, np.arange(1, 60))
    below = np.asarray(
        Q.wrapped_angle_bin(jnp.asarray(np.nextafter(grid[1:], -np.inf)))
    )
    np.testing.assert_array_equal(below, np.arange(1, 60))
    gap = [grid[-1], np.float32(math.pi), np.float32(-3.13), np.nextafter(grid[0], -4)]
    np.testing.assert_array_equal(
        np.asarray(Q.wrapped_angle_bin(jnp.asarray(gap, jnp.float32))), [0, 0, 0, 0]
    )
    # Wrap-around: θ and θ + 2π share a bin.
    np.testing.assert_array_equal(
        np.asarray(Q.angle_bin(jnp.asarray([0.3, 0.3 + 2 * math.pi], jnp.float32))),
        [int(Q.angle_bin(jnp.float32(0.3)))] * 2,
    )


def test_scalar_angle_bin_equals_the_listing_wrap_at_every_edge():
    """The learner's scalar path (a subtraction of 2π away from bin edges) gives the
    listing's bin, atan2(sin θ, cos θ), also for θ a few ulps from an edge after
    one or two turns, where the two wraps round differently."""
    grid = Q.angle_grid()
    thetas = []
    for turns in (-2, -1, 0, 1, 2):
        centre = grid.astype(np.float64) + 2 * math.pi * turns
        for ulps in range(-3, 4):
            thetas.append(np.float32(centre) + ulps * np.spacing(np.float32(centre)))
    thetas = np.concatenate(thetas + [np.float32([np.nan, 70.0, -1e5, 3.1415927])])
    bins = jax.jit(jax.vmap(Q.angle_bin))  # each θ a scalar: the fast path, vmapped
    scalar = np.array([int(Q.angle_bin(jnp.float32(t))) for t in thetas[:40]])
    listing = np.asarray(Q.wrapped_angle_bin(task.wrap_angle(jnp.asarray(thetas))))
    np.testing.assert_array_equal(scalar, listing[:40])
    np.testing.assert_array_equal(np.asarray(bins(jnp.asarray(thetas))), listing)
    # The edge cases are real: the bare subtraction alone gives other bins there.
    fast = thetas - np.float32(2 * math.pi) * np.round(thetas / np.float32(2 * math.pi))
    plain = np.asarray(Q.wrapped_angle_bin(jnp.asarray(fast, jnp.float32)))
    assert np.sum(plain[:-4] != listing[:-4]) > 0


def test_velocity_bins_match_listing_and_spec():
    grid = Q.velocity_grid()
    assert (grid[0], grid[-1]) == (-8.0, 8.0)
    rng = np.random.default_rng(1)
    vs = np.concatenate(
        [
            rng.uniform(-12, 12, 3000),
            grid,
            np.nextafter(grid, np.inf),
            np.nextafter(grid, -np.inf),
            [-100.0, 100.0],
        ]
    ).astype(np.float32)
    got = np.asarray(Q.velocity_bin(jnp.asarray(vs)))
    want = np.array([listing_velocity_bin(float(v), grid) for v in vs])
    np.testing.assert_array_equal(got, want)
    # SPEC §2: bin 0 is v <= S_0, bin k is (S_{k-1}, S_k], bin 60 is v >= S_59.
    np.testing.assert_array_equal(
        np.asarray(Q.velocity_bin(jnp.asarray([-8.0, -9.0, 8.0, 9.0], jnp.float32))),
        [0, 0, 60, 60],
    )
    np.testing.assert_array_equal(
        np.asarray(Q.velocity_bin(jnp.asarray(grid[1:-1]))), np.arange(1, 59)
    )


def _one_table(fill=None):
    table = np.zeros((1, Q.TABLE_SIZE), np.float32)
    if fill is not None:
        table[0] = fill
    return Q.Learners(
        jnp.asarray(table), jax.random.key_data(jax.random.split(jax.random.key(3), 1))
    )


def test_one_q_update_matches_hand_computation():
    env = task.make_params(variant="tabular", episode_seconds=2.5 * ENV.dt)
    assert env.max_steps == 1
    qp = Q.QParams(episodes=10)
    rng = np.random.default_rng(2)
    fill = rng.uniform(-1, 1, Q.TABLE_SIZE).astype(np.float32)
    learners = _one_table(fill)
    new, stats = Q.train_chunk(learners, jnp.int32(4), 1, env, qp)
    # By hand: episode 4 starts at its drawn angle at rest with zero torque.
    base = jax.random.wrap_key_data(learners.keys[0])
    theta0, _ = Q._episode_draws(base, jnp.int32(4), env)
    theta0 = float(theta0)
    x = np.asarray(
        phys.rk4_step(
            jnp.array([theta0, 0.0], jnp.float32), jnp.float32(0.0), env.dt, env.physics
        )
    )
    reward = -math.cos(float(x[0]))
    s_old = int(Q.state_index(jnp.float32(theta0), jnp.float32(0.0)))
    s_new = int(Q.state_index(jnp.float32(x[0]), jnp.float32(x[1])))
    alpha = 0.9 * (1 - 4 / 10)
    expected = fill.copy()
    target = reward + 0.9 * fill[s_new : s_new + 3].max()
    expected[s_old + 1] = (1 - alpha) * fill[s_old + 1] + alpha * target
    np.testing.assert_allclose(
        np.asarray(new.tables[0]), expected, rtol=1e-6, atol=1e-6
    )
    assert float(stats.episode_return[0, 0]) == pytest.approx(reward, rel=1e-5)


def test_tie_breaking_default_and_quirk():
    tied = jnp.zeros((3,), jnp.float32)
    us = jnp.linspace(0.0, 0.999, 300, dtype=jnp.float32)
    picks = np.asarray(jax.vmap(lambda u: Q.greedy_action(tied, u, False))(us))
    assert set(picks.tolist()) == {0, 1, 2}  # uniform among the three maxima
    assert np.bincount(picks).min() == 100
    two = jnp.array([1.0, 0.0, 1.0], jnp.float32)
    picks2 = set(np.asarray(jax.vmap(lambda u: Q.greedy_action(two, u, False))(us)))
    assert picks2 == {0, 2}
    # The listing's MaxValue: every tie goes to action 3 (index 2, −Tmax)...
    assert int(Q.greedy_action(tied, jnp.float32(0.1), True)) == 2
    assert int(Q.greedy_action(jnp.array([1.0, 1.0, 0.0]), jnp.float32(0.1), True)) == 2
    # ...and a strict maximum still wins.
    assert int(Q.greedy_action(jnp.array([0.0, 2.0, 1.0]), jnp.float32(0.1), True)) == 1


def test_no_terminal_update_quirk():
    # Two steps: zero torque, then a greedy +Tmax that is big enough to pass 2π.
    physics = phys.PendulumParams(max_torque=5e5)
    env = task.make_params(physics, variant="tabular", episode_seconds=3.5 * ENV.dt)
    assert env.max_steps == 2
    fill = np.zeros(Q.TABLE_SIZE, np.float32)
    fill[0::3] = 1.0  # action 0 (+Tmax) is greedy everywhere
    results = {}
    for quirk in (False, True):
        qp = Q.QParams(episodes=10, epsilon=0.0, no_terminal_update=quirk)
        new, stats = Q.train_chunk(_one_table(fill), jnp.int32(1), 1, env, qp)
        assert bool(stats.terminated[0, 0])
        results[quirk] = np.asarray(new.tables[0]) - fill
    default_changes = np.flatnonzero(results[False])
    quirk_changes = np.flatnonzero(results[True])
    # Default: the first step's update plus the terminal update toward R = −(20 − t).
    assert len(default_changes) == 2
    assert len(quirk_changes) == 1
    terminal = (set(default_changes) - set(quirk_changes)).pop()
    assert terminal % 3 == 0  # it was the +Tmax action that terminated
    # Pulled toward R = −(T_episode − t) with t = 2Δt and no bootstrap.
    alpha = 0.9 * (1 - 1 / 10)
    target = -(env.episode_seconds - 2 * env.dt)
    expected = (1 - alpha) * 1.0 + alpha * target - 1.0
    assert results[False][terminal] == pytest.approx(expected, rel=1e-5)


def test_chunked_training_equals_one_call():
    qp = Q.QParams(episodes=400)
    learners = Q.init_learners(jax.random.key(5), 2)
    whole, stats = Q.train_chunk(learners, jnp.int32(1), 400, ENV, qp)
    half, s1 = Q.train_chunk(learners, jnp.int32(1), 150, ENV, qp)
    half, s2 = Q.train_chunk(half, jnp.int32(151), 250, ENV, qp)
    np.testing.assert_array_equal(np.asarray(whole.tables), np.asarray(half.tables))
    np.testing.assert_array_equal(
        np.asarray(stats.episode_return),
        np.concatenate(
            [np.asarray(s1.episode_return), np.asarray(s2.episode_return)], 1
        ),
    )
    # Learners are independent: different keys give different tables.
    assert not np.array_equal(np.asarray(whole.tables[0]), np.asarray(whole.tables[1]))


def test_short_training_improves_greedy_return():
    qp = Q.QParams(episodes=3000)
    learners = Q.init_learners(jax.random.key(11), 3)
    before, _ = exp.evaluate_tables(
        np.asarray(learners.tables), np.asarray(learners.keys), ENV, qp
    )
    trained, _ = Q.train_chunk(learners, jnp.int32(1), 3000, ENV, qp)
    after, _ = exp.evaluate_tables(
        np.asarray(trained.tables), np.asarray(trained.keys), ENV, qp
    )
    ret_before = np.mean([m["greedy_return"] for m in before])
    ret_after = np.mean([m["greedy_return"] for m in after])
    # Hanging still earns about −309; swinging up earns far more.
    assert ret_before < -200
    assert ret_after > ret_before + 150


def test_rollout_metrics_on_a_known_trajectory():
    dt = 0.1
    theta = np.concatenate([np.linspace(0, 3.0, 50), np.full(150, 3.1)])
    torque = np.where(np.arange(200) % 2 == 0, 0.0, 20.0)
    m = task.rollout_metrics(theta, torque, dt)
    assert m["success"]  # 15 s upright in a row
    assert m["zero_torque_fraction"] == pytest.approx(0.5)
    assert m["oscillation_centre_rad"] == pytest.approx(3.1)
    # Within 5 % of 3.1 from θ ≥ 2.945: the ramp passes it at step 50 (t = 5.0 s).
    assert m["settling_time_s"] == pytest.approx(5.0)
    short = task.rollout_metrics(np.full(50, 3.1), np.zeros(50), dt)
    assert not short["success"]  # only 5 s


def test_learners_split_over_two_devices_equal_one_device(tmp_path):
    # `neatq` splits the learners over host devices (shard_map); each learner's
    # table, metrics and trajectory must not depend on it.
    smoke = Path(__file__).resolve().parents[1] / "configs" / "smoke_qtable.toml"
    runs = {}
    for n in (1, 2):
        env = {**env_with_host_devices(), "NEATQ_HOST_DEVICES": str(n)}
        out = tmp_path / f"dev{n}"
        cmd = [sys.executable, "-m", "neatq_jax.cli", "train", str(smoke), "--out",
               str(out), "--no-report"]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
        assert ("2 learners over 2 devices" in done.stderr) == (n == 2)
        runs[n] = out
    for name in ("qtable.npy", "trajectory.csv", "learner_keys.npy"):
        assert (runs[1] / name).read_bytes() == (runs[2] / name).read_bytes(), name
    wall = {"wall_time_s", "env_steps_per_s", "compile_time_s"}

    def lines(run):
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k not in wall} for r in rows]

    assert lines(runs[1]) == lines(runs[2]) and len(lines(runs[1])) == 3

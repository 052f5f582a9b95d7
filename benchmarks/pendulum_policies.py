"""Which frozen policies swing up and balance the printed pendulum (issue #13)?

    python benchmarks/pendulum_policies.py            # 2,000,000 random policies
    python benchmarks/pendulum_policies.py --random 100000
    python benchmarks/pendulum_policies.py --solution RUN_DIR

A NEAT+Q network without hidden nodes acts greedily on ``argmax_a σ(w_a · x + b_a)``
= ``argmax_a (w_a · x + b_a)``: a linear policy of its inputs ``x`` (the wrapped
angle / π and the velocity / 8). This script runs, frozen from the standard start
(at rest, hanging down) with the pendulum_neatq config's physics (20 N m):

1. random linear policies on the network's inputs (directions uniform on the
   sphere: the argmax does not change when (W, b) is scaled);
2. the bang-bang family on those inputs (+T where c · x > d, −T where c · x < −d,
   0 between) over a grid of directions c and bands d;
3. a hand-made switching controller (torque along the velocity while far from
   upright, a PD law within ``zone`` of upright) over a grid of gains: it needs a
   nonlinearity (the switch) that only hidden nodes give a network.

It prints how many of each succeed (10 s in a row within ±30° of upright), and for
the switching controller how robust its successes are from 100 perturbed starts
(±0.1 rad, ±0.1 rad/s, as ``neatq evaluate --perturb``).

``--solution RUN_DIR`` instead plays a run's saved network, one without hidden
nodes (:func:`neatq_jax.controller.load_controller`, on the run's own physics), as
the same linear policy, then 2,000 copies of it with Gaussian noise of 0.03, 0.1 and
0.3 on each of its nine weights: how thin the set of linear policies that succeed is
around it.
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.config import ConfigError
from neatq_jax.controller import load_controller
from neatq_jax.experiments import load, pendulum_neatq
from neatq_jax.genome import network
from neatq_jax.genome.layout import KIND_HIDDEN, output_slots
from neatq_jax.tasks import pendulum as task


def frozen_success(policy, key: jax.Array, params: task.EnvParams) -> jax.Array:
    """Whether ``policy(obs [2]) -> action`` succeeds from ``key``'s start (bool)."""
    obs, state = task.reset_state(key, params)

    def body(carry, _):
        obs, state, won, over = carry
        obs, state, _, term, trunc, info = task.advance(state, policy(obs), params)
        return (obs, state, won | (info["success"] & ~over), over | term | trunc), None

    init = (obs, state, jnp.bool_(False), jnp.bool_(False))
    (_, _, won, _), _ = jax.lax.scan(body, init, None, params.max_steps)
    return won


def linear(w: jax.Array, b: jax.Array):
    """The greedy policy of a network without hidden nodes: ``w [2, 3]``, ``b [3]``."""
    return lambda obs: jnp.argmax(obs @ w + b).astype(jnp.int32)


def switching(k_angle: jax.Array, k_rate: jax.Array, zone: jax.Array):
    """Torque along the velocity, or −(k_angle · error + k_rate · velocity) within
    ``zone`` rad of upright; actions 0 (+T) and 2 (−T)."""

    def policy(obs):
        angle, rate = obs[0] * math.pi, obs[1] * task.VELOCITY_BOUND
        error = jnp.where(angle > 0, angle - math.pi, angle + math.pi)
        u = jnp.where(jnp.abs(error) < zone, -(k_angle * error + k_rate * rate), rate)
        return jnp.where(u > 0, 0, 2).astype(jnp.int32)

    return policy


def linear_weights(genome, neat) -> tuple[np.ndarray, np.ndarray]:
    """``w [n_in, n_out]`` and ``b [n_out]`` of a genome without hidden nodes: its
    dense weights' input and bias rows, output columns."""
    if (np.asarray(genome.node_kind) == KIND_HIDDEN).any():
        raise SystemExit("pendulum_policies.py: error: --solution's network has "
                         "hidden nodes")
    w, outs = np.asarray(network.dense_weights(genome)), output_slots(neat)
    return w[: neat.n_inputs, outs], w[neat.n_inputs, outs]


def near_solution(run_dir: str) -> None:
    """Print whether a run's saved linear network succeeds on the run's physics,
    and how often its noisy copies do."""
    try:
        ctrl = load_controller(run_dir)
    except ConfigError as err:  # not a run directory, a damaged solution.json
        raise SystemExit(f"pendulum_policies.py: error: {err}") from None
    params = ctrl.params
    w, b = (jnp.asarray(a) for a in linear_weights(ctrl.genome, ctrl.neat))
    won, _ = count(linear, params, w[None], b[None])
    print(f"{run_dir}: succeeds frozen: {bool(won)}")
    for sigma in (0.03, 0.1, 0.3):
        # one noise draw over the weight rows and the bias row together
        noise = sigma * jax.random.normal(jax.random.key(5),
                                          (2000, w.shape[0] + 1, w.shape[1]))
        won, _ = count(linear, params, w + noise[:, :-1], b + noise[:, -1])
        print(f"  noise {sigma:g} on every weight: {won} of 2,000 succeed")


def count(make, params, *grids) -> tuple[int, jax.Array]:
    """Successes of ``make(*g)`` for every row ``g`` of ``grids``, and their mask."""
    start = jax.random.key(0)
    won = jax.jit(jax.vmap(lambda *g: frozen_success(make(*g), start, params)))(*grids)
    return int(won.sum()), won


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--random", type=int, default=2_000_000,
                    help="random linear policies to try")
    ap.add_argument("--solution", metavar="RUN_DIR",
                    help="a NEAT+Q pendulum run whose saved network has no hidden node")
    args = ap.parse_args()
    if args.solution:
        near_solution(args.solution)
        return
    cfg, _ = load("pendulum_neatq")
    setup = pendulum_neatq.make_setup(cfg)
    params, perturbed = setup.standard, setup.perturbed
    print(f"pendulum_neatq physics: max torque {cfg['pendulum']['max_torque']} N m, "
          f"Δt {params.dt:.4f} s, {params.max_steps} decisions, goal "
          f"{params.goal_steps} in a row")

    t0 = time.perf_counter()
    kw, kb = jax.random.split(jax.random.key(1))
    w = jax.random.normal(kw, (args.random, 2, 3))
    b = jax.random.normal(kb, (args.random, 3))
    won, _ = count(linear, params, w, b)
    print(f"random linear policies: {won} of {args.random:,} succeed "
          f"({time.perf_counter() - t0:.0f} s)")

    phi, band = np.meshgrid(np.linspace(0, 2 * np.pi, 721)[:-1],
                            np.linspace(-0.5, 1.5, 41))
    c = np.stack([np.cos(phi.ravel()), np.sin(phi.ravel())], -1)
    w = jnp.asarray(np.stack([c, np.zeros_like(c), -c], -1), jnp.float32)
    b = jnp.asarray(np.stack([0 * band.ravel(), band.ravel(), 0 * band.ravel()], -1),
                    jnp.float32)
    won, _ = count(linear, params, w, b)
    print(f"bang-bang linear policies: {won} of {phi.size:,} succeed")

    grid = np.meshgrid(np.linspace(0.5, 20, 20), np.linspace(0, 5, 21),
                       np.linspace(0.2, 1.5, 14))
    gains = [jnp.asarray(g.ravel(), jnp.float32) for g in grid]
    won, mask = count(switching, params, *gains)
    print(f"switching controllers: {won} of {mask.size:,} gain settings succeed")
    if won:
        keys = jax.random.split(jax.random.key(2), 100)
        idx = jnp.flatnonzero(mask)
        rate = jax.jit(jax.vmap(lambda *g: jax.vmap(
            lambda k: frozen_success(switching(*g), k, perturbed))(keys).mean()))(
            *(g[idx] for g in gains))
        print(f"  their perturbed-start success: median {float(jnp.median(rate)):.0%}, "
              f"max {float(rate.max()):.0%}, {float((rate >= 0.5).mean()):.0%} of "
              "them at ≥ 50 %")


if __name__ == "__main__":
    main()

"""How rare are swing-up-and-balance policies among small networks? (issue 4)

    python benchmarks/pendulum_census.py                     # census + search
    python benchmarks/pendulum_census.py --samples 20000 --search-seeds 1  # quick
    python benchmarks/pendulum_census.py --max-torque 100 --search-seeds 1

The thesis reports that NEAT+Q solved the pendulum in generation 1 with a network
that has no hidden node. This script measures how hard the SPEC §5 task is for
such networks, without NEAT and without learning, using the package's own task:

- **census**: the greedy policy of ``--samples`` random networks per architecture
  (weights uniform in ±``--init-range``, NEAT's initial ±1 by default, which the
  issue-4 figures predate: they used ±2.5; inputs, bias → H sigmoid hidden nodes
  → 3 outputs, all links present) is rolled out once from rest. It counts the
  policies that meet the success criterion and the best return;
- **search**: a direct policy search on the same networks: truncation selection of
  the top 10 % by return, elites kept, uniform weight perturbation ±``--sigma``,
  deterministic greedy evaluation, ``--generations`` generations of
  ``--pop`` networks, for ``--search-seeds`` seeds.

Success is counted under two criteria: SPEC's (10 s in a row within ±30° of
upright) and the C++ listing's test as printed, ``R >= cos(pi/6)*DT``, applied
to the NEAT+Q reward R = (1 − cos θ)Δt, i.e. 10 s in a row with
1 − cos θ ≥ cos 30°, i.e. more than 82° from hanging (within 98° of upright).
``--max-torque`` changes the torque limit (SPEC: 20 N m) to show how the counts
depend on it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

from neatq_jax.physics import pendulum as phys  # noqa: E402
from neatq_jax.tasks import pendulum as task  # noqa: E402

LISTING_COS = 1.0 - math.cos(math.pi / 6.0)  # cos θ at the listing's threshold


def _rollout(params, env: task.EnvParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Greedy episode of one network ``(W_hidden [H, 3], W_out [3, 3 + H])``.

    Returns the return and the longest runs (steps) that meet SPEC's and the
    listing's upright tests.
    """
    w_hidden, w_out = params
    obs0, state0 = task.reset_state(jax.random.key(0), env)

    def body(carry, _):
        obs, state, done, ret, run, best, run_l, best_l = carry
        z = jnp.concatenate([obs, jnp.ones((1,), obs.dtype)])
        h = jax.nn.sigmoid(w_hidden @ z)
        # Sigmoid outputs are monotone, so the greedy action is the argmax of
        # the output pre-activations.
        action = jnp.argmax(w_out @ jnp.concatenate([z, h])).astype(jnp.int32)
        obs2, state2, reward, term, trunc, _ = task.advance(state, action, env)
        live = ~done
        cos = jnp.cos(state2.theta)
        up = live & ~term & (cos <= -task.UPRIGHT_COS)
        up_l = live & ~term & (cos <= LISTING_COS)
        run = jnp.where(up, run + 1, 0)
        run_l = jnp.where(up_l, run_l + 1, 0)
        ret = ret + jnp.where(live, reward, 0.0)
        return (obs2, state2, done | term | trunc, ret, run, jnp.maximum(best, run),
                run_l, jnp.maximum(best_l, run_l)), None

    zero = jnp.int32(0)
    init = (obs0, state0, jnp.bool_(False), jnp.float32(0.0), zero, zero, zero, zero)
    out, _ = jax.lax.scan(body, init, None, length=env.max_steps)
    return out[3], out[5], out[7]


def _evaluate(env: task.EnvParams):
    """Jitted batched rollout: ``[R, ...]`` networks → (returns, runs, listing runs)."""
    return jax.jit(jax.vmap(lambda p: _rollout(p, env)))


def _random_networks(key: jax.Array, n: int, hidden: int, init_range: float = 1.0):
    """``n`` networks with weights uniform in ±``init_range``."""
    k1, k2 = jax.random.split(key)
    lo, hi = -init_range, init_range
    return (jax.random.uniform(k1, (n, hidden, 3), jnp.float32, lo, hi),
            jax.random.uniform(k2, (n, 3, 3 + hidden), jnp.float32, lo, hi))


def census(evaluate, hidden: int, samples: int, goal: int, init_range: float = 1.0,
           chunk: int = 50_000):
    """Counts of random greedy policies meeting each criterion, and the best return."""
    solved = solved_l = 0
    best_ret = 0.0
    for start in range(0, samples, chunk):
        n = min(chunk, samples - start)
        nets = _random_networks(jax.random.key(1000 + start), n, hidden, init_range)
        ret, run, run_l = (np.asarray(x) for x in evaluate(nets))
        solved += int((run >= goal).sum())
        solved_l += int((run_l >= goal).sum())
        best_ret = max(best_ret, float(ret.max()))
    return solved, solved_l, best_ret


def search(evaluate, hidden: int, seed: int, pop: int, generations: int,
           sigma: float, goal: int, init_range: float = 1.0
           ) -> tuple[int | None, float]:
    """Truncation-selection policy search; (generation of the first SPEC success or
    None, best return)."""
    key = jax.random.key(seed)
    key, k0 = jax.random.split(key)
    nets = _random_networks(k0, pop, hidden, init_range)
    n_elite = max(1, pop // 10)
    best = 0.0
    for gen in range(1, generations + 1):
        ret, run, _ = (np.asarray(x) for x in evaluate(nets))
        best = max(best, float(ret.max()))
        if (run >= goal).any():
            return gen, best
        elite_idx = np.argsort(-ret)[:n_elite]
        key, k_parent, *k_noise = jax.random.split(key, 2 + len(nets))
        parents = jax.random.randint(k_parent, (pop,), 0, n_elite)
        nets = tuple(
            (x[elite_idx][parents]
             + sigma * jax.random.uniform(k, x[elite_idx][parents].shape,
                                          jnp.float32, -1.0, 1.0)
             ).at[:n_elite].set(x[elite_idx])
            for x, k in zip(nets, k_noise, strict=True)
        )
    return None, best


def main() -> None:
    """Print the census table and the search results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200_000,
                        help="random networks per architecture")
    parser.add_argument("--hidden", type=int, nargs="+", default=[0, 1, 3])
    parser.add_argument("--pop", type=int, default=1000)
    parser.add_argument("--generations", type=int, default=100)
    parser.add_argument("--sigma", type=float, default=0.25)
    parser.add_argument("--search-seeds", type=int, default=4)
    parser.add_argument("--search-hidden", type=int, nargs="+", default=[0, 4])
    parser.add_argument("--max-torque", type=float, default=20.0,
                        help="torque limit [N m] (SPEC: 20, below m g L d = 98.1)")
    parser.add_argument("--init-range", type=float, default=1.0,
                        help="census weights uniform in ± this (NEAT's initial: 1)")
    args = parser.parse_args()
    for name in ("samples", "pop", "generations", "search_seeds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.max_torque <= 0:
        parser.error("--max-torque must be positive")
    if args.init_range <= 0:
        parser.error("--init-range must be positive")
    print_machine()
    physics = phys.PendulumParams(max_torque=args.max_torque)
    env = task.make_params(physics, variant="neatq")
    goal = env.goal_steps
    print(f"task: SPEC §5 pendulum, ±{args.max_torque:g} N m, {env.max_steps} steps "
          f"of {env.dt:.4f} s; success = {goal} steps in a row upright")
    print(f"\ncensus: {args.samples:,} random greedy networks per row, weights in "
          f"±{args.init_range:g}")
    print(f"{'hidden':>6} {'SPEC ±30°':>10} {'listing ±98°':>12} {'best return':>11}"
          f" {'s':>5}")
    for hidden in args.hidden:
        t0 = time.perf_counter()
        solved, solved_l, best = census(_evaluate(env), hidden, args.samples, goal,
                                        args.init_range)
        print(f"{hidden:>6} {solved:>10} {solved_l:>12} {best:>11.2f}"
              f" {time.perf_counter() - t0:>5.0f}")
    print(f"\nsearch: pop {args.pop}, top 10 % kept, ±{args.sigma} perturbation, "
          f"{args.generations} generations ({args.pop * args.generations:,} "
          "greedy episodes per seed)")
    for hidden in args.search_hidden:
        evaluate = _evaluate(env)
        rows = [search(evaluate, hidden, s, args.pop, args.generations, args.sigma,
                       goal, args.init_range) for s in range(args.search_seeds)]
        gens = ["-" if g is None else str(g) for g, _ in rows]
        solved = sum(g is not None for g, _ in rows)
        print(f"  {hidden} hidden: solved {solved}/{len(rows)} seeds; generation "
              f"{', '.join(gens)}; best return "
              f"{', '.join(f'{b:.1f}' for _, b in rows)}")


if __name__ == "__main__":
    main()

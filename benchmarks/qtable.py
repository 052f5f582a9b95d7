"""Tabular Q-learning throughput: env-steps/s for R learners, and the full thesis run.

    python benchmarks/qtable.py              # R = 1, 8, 32, 128 and the 1M-episode run
    python benchmarks/qtable.py --skip-full     # throughput table only
    NEATQ_HOST_DEVICES=1 python benchmarks/qtable.py   # all learners on one core

The full run (the thesis' ≈5 min C++ timing) always uses the C++ listing's pendulum
(m = 15 kg, L = 1.5 m: 357 steps per episode), which that timing ran, so the ratio
compares like with like; the throughput table uses the thesis text's (``--listing``
switches it too).

Step slots are every episode's ``steps_per_episode``, which the compiled loop
executed until 2026-12-19 (a terminated episode idled through the rest); now an
episode stops when it terminates, so the loop executes only the useful steps, the
ones an episode really took, and "M slots/s" is the old loop's work per second.

The script starts JAX with one host device per core, as ``neatq`` does, and splits
the learners over them as ``neatq train`` does (``qtable.train_chunk`` with
``qtable.learner_mesh``): each device runs its share of the learners one after
another, with no communication. Its programs hash their random bits as the
trainer's do (``neatq_jax._threefry``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# Before JAX starts: one XLA host device per core, as the `neatq` command does.
import neatq_jax._host_devices  # noqa: F401

# isort: split
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

from neatq_jax import qtable as Q  # noqa: E402
from neatq_jax._threefry import UnrolledJit  # noqa: E402
from neatq_jax.tasks import pendulum as task  # noqa: E402

THESIS_CPP_S = 300.0


def throughput(num_learners: int, episodes: int, env, qp) -> dict[str, float]:
    """Time ``episodes`` episodes for each of ``num_learners`` learners."""
    mesh = Q.learner_mesh(num_learners)
    fn = UnrolledJit(lambda ls, e: Q.train_chunk(ls, e, episodes, env, qp, mesh))
    learners = Q.init_learners(jax.random.key(0), num_learners)
    t0 = time.perf_counter()
    compiled = fn.lower(learners, jnp.int32(1)).compile()
    learners = jax.device_put(learners, compiled.input_shardings[0][0])
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(learners, jnp.int32(1)))  # warm
    t0 = time.perf_counter()
    _, stats = jax.block_until_ready(compiled(learners, jnp.int32(1 + episodes)))
    run_s = time.perf_counter() - t0
    slots = num_learners * episodes * env.max_steps
    return {
        "R": num_learners,
        "compile_s": compile_s,
        "run_s": run_s,
        "slots_per_s": slots / run_s,
        "useful_per_s": float(np.asarray(stats.length).sum()) / run_s,
    }


def full_run(env, qp, chunk: int = 50_000, episodes: int | None = None) -> dict:
    """The thesis workload: one learner, 1,000,000 episodes, in compiled chunks.

    ``episodes`` (a multiple of ``chunk``) runs only the first episodes of that
    ``qp.episodes``-long run, for scaled-down timings.
    """
    episodes = qp.episodes if episodes is None else episodes
    chunk = min(chunk, episodes)
    if episodes % chunk:
        raise ValueError(f"episodes={episodes} is not a multiple of chunk={chunk}")
    fn = UnrolledJit(lambda ls, e: Q.train_chunk(ls, e, chunk, env, qp))
    learners = Q.init_learners(jax.random.key(0), 1)
    t0 = time.perf_counter()
    compiled = fn.lower(learners, jnp.int32(1)).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    useful = 0
    for start in range(1, episodes + 1, chunk):
        learners, stats = compiled(learners, jnp.int32(start))
        useful += int(np.asarray(stats.length).sum())
    jax.block_until_ready(learners)
    return {"compile_s": compile_s, "run_s": time.perf_counter() - t0,
            "useful_steps": useful, "episodes": episodes,
            "step_slots": episodes * env.max_steps}


def main() -> None:
    """Print the throughput table and the full-run wall time."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learners", type=int, nargs="+", default=[1, 8, 32, 128])
    parser.add_argument("--steps-budget", type=float, default=40e6,
                        help="step slots per throughput measurement")
    parser.add_argument("--skip-full", action="store_true")
    parser.add_argument("--listing", action="store_true",
                        help="the C++ listing's pendulum (m = 15, L = 1.5)")
    args = parser.parse_args()
    print_machine()
    physics = Q.physics_from_listing() if args.listing else None
    env = task.make_params(physics, variant="tabular")
    qp = Q.QParams()
    print(f"pendulum dt={env.dt:.7f}s, {env.max_steps} step slots per episode, "
          f"devices={jax.device_count()}")
    head = ("R", "compile s", "run s", "M slots/s", "M useful/s")
    print(f"{head[0]:>5} {head[1]:>10} {head[2]:>8} {head[3]:>10} {head[4]:>11}")
    for r in args.learners:
        episodes = max(1, int(args.steps_budget / (r * env.max_steps)))
        row = throughput(r, episodes, env, qp)
        print(f"{r:>5} {row['compile_s']:>10.2f} {row['run_s']:>8.2f} "
              f"{row['slots_per_s'] / 1e6:>10.2f} {row['useful_per_s'] / 1e6:>11.2f}")
    if not args.skip_full:
        listing = task.make_params(Q.physics_from_listing(), variant="tabular")
        full = full_run(listing, qp)
        total = full["compile_s"] + full["run_s"]
        print(f"full run (the listing's pendulum, {listing.max_steps} steps per "
              f"episode): 1 learner x {qp.episodes:,} episodes: {full['run_s']:.1f} s "
              f"run + {full['compile_s']:.1f} s compile = {total:.1f} s; "
              f"{full['useful_steps'] / full['run_s'] / 1e6:.2f} M useful steps/s; "
              f"thesis C++ ~{THESIS_CPP_S:.0f} s -> {THESIS_CPP_S / total:.1f}x")


if __name__ == "__main__":
    main()

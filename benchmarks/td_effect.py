"""Does TD learning make a network better on its own? (issue 13)

    python benchmarks/td_effect.py walker_neatq_thesis --episodes 10
    python benchmarks/td_effect.py pendulum_neatq_thesis --episodes 100 \\
        --variant listing: --variant c2:neatq.output_scale=2.0,neatq.learning_rate=0.05

For each variant (``name:section.key=value,...`` on top of the config) one
generation of the config's initial population learns for ``--episodes`` episodes
per individual (uniform selection). Each network is then run frozen and greedy
from the task's standard start, before learning (the genome's weights) and after
(its learned weights). The table gives how far learning moved the weights (the
largest |Δw| of each network: median and max), the mean frozen return before and
after, and the share of networks whose frozen return rose or fell. TD learning
helps NEAT+Q's frozen controllers only where "after" beats "before".
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

from neatq_jax import experiments  # noqa: E402
from neatq_jax import genome as G  # noqa: E402
from neatq_jax.experiments.neatq_program import candidate_keys  # noqa: E402
from neatq_jax.rundir import RunDir  # noqa: E402


def effect(config: str, overrides: list[str], episodes: int, seed: int) -> dict:
    """Learning's effect on one generation's networks (see the module docstring)."""
    sets = [*overrides, "neatq.selection=uniform",
            f"neatq.episodes_per_individual={episodes}", "neatq.success=greedy"]
    cfg, exp = experiments.load(config, sets, seed)
    program = exp.program(cfg, RunDir.create(Path(tempfile.mkdtemp()) / "run"))
    state = program.initial_state()
    pop = state["neat"].population
    res, _ = program._play(pop, 1, state["obs_stats"])
    before = jax.vmap(G.dense_weights)(pop)
    iters = jax.vmap(G.max_iterations)(pop)
    keys = candidate_keys(jax.random.key(seed), 1)
    frozen = {}
    for name, w in (("before", before), ("after", res.weights)):
        out = program._frozen_test(pop.node_kind, iters, w, keys,
                                   program.setup.standard, state["obs_stats"])
        frozen[name] = out["returns"][:, 0]
    moved = np.asarray(jnp.abs(res.weights - before).max(axis=(1, 2)))
    diff = frozen["after"] - frozen["before"]
    return {"dw_median": float(np.median(moved)), "dw_max": float(moved.max()),
            "before": float(frozen["before"].mean()),
            "after": float(frozen["after"].mean()),
            "better": float(np.mean(diff > 1e-6)),
            "worse": float(np.mean(diff < -1e-6)),
            "learning_return": float(np.mean(res.mean_return))}


def main() -> None:
    """One row per variant."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variant", action="append", default=[])
    args = parser.parse_args()
    print_machine()
    variants = [v.partition(":") for v in args.variant] or [("listing", ":", "")]
    print(f"{args.config}, {args.episodes} learning episodes per network, seed "
          f"{args.seed}")
    print(f"{'variant':>12} {'|dw| med':>8} {'|dw| max':>8} {'learning':>9} "
          f"{'frozen before':>13} {'after':>8} {'better':>7} {'worse':>6}")
    for name, _, rest in variants:
        r = effect(args.config, [x for x in rest.split(",") if x], args.episodes,
                   args.seed)
        print(f"{name:>12} {r['dw_median']:>8.3f} {r['dw_max']:>8.3f} "
              f"{r['learning_return']:>9.3f} {r['before']:>13.3f} {r['after']:>8.3f} "
              f"{r['better']:>7.2f} {r['worse']:>6.2f}", flush=True)


if __name__ == "__main__":
    main()

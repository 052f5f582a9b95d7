"""How many lanes should the frozen greedy episodes run on? (``Frozen.lanes``)

    neatq train walker_neatq --out runs/w0
    python benchmarks/frozen_lanes.py runs/w0 --lanes 8 16 32 64 128 256 1000

``frozen_outcomes`` plays B episodes on L lanes; a lane whose episode ends starts
the next. Few lanes idle less behind one long episode, many amortise each step's
fixed cost. Two workloads, each timed warm (best of ``--repeats``) per L:

- ``population``: a generation's greedy test — B = ``--networks`` networks (the
  run's saved network with Gaussian noise of width ``--sigma`` on its enabled
  links, so some fall at once and some walk) from the standard start;
- ``perturbed``: ``neatq evaluate --perturb N`` — the saved network from
  ``--perturb`` perturbed starts.

Prints per workload and L the seconds, the episodes' total steps, and whether the
outcomes (success and length per episode) equal those of one lane per episode.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from _machine import machine_info
from walker_policies import load

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import artefacts

NOISE_KEY = 0x1A4E5


def workloads(program, genome, networks: int, sigma: float, perturb: int) -> dict:
    """``name -> (ws [B, N, N], kinds [B, N], iters [B], keys [B], params)``."""
    w = G.dense_weights(genome)
    noise = jax.random.normal(jax.random.key(NOISE_KEY), (networks, *w.shape))
    ws = jnp.where(w != 0, w + sigma * noise, 0.0).at[0].set(w)

    def rep(x, b):
        return jnp.broadcast_to(x, (b, *x.shape))

    kinds, iters = genome.node_kind, G.max_iterations(genome)
    std_key = artefacts.eval_key(program.cfg["seed"], artefacts.PERTURBED_KEY)
    keys = jax.random.split(std_key, perturb)
    return {
        "population": (ws, rep(kinds, networks), rep(iters, networks),
                       rep(keys[0], networks), program.setup.standard),
        "perturbed": (rep(w, perturb), rep(kinds, perturb), rep(iters, perturb),
                      keys, program.setup.perturbed),
    }


def time_lanes(program, stats, inputs, lanes: int, repeats: int):
    """Best warm seconds and the outcomes of ``inputs`` on ``lanes`` lanes."""
    fz = program.frozen._replace(lanes=lanes)
    run = jax.jit(NQ.frozen_outcomes, static_argnums=4)
    ws, kinds, iters, keys, params = inputs
    out = jax.block_until_ready(run(ws, kinds, iters, keys, fz, params, program.hp,
                                    stats))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(ws, kinds, iters, keys, fz, params, program.hp,
                                  stats))
        best = min(best, time.perf_counter() - t0)
    return best, jax.device_get(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", help="a walker_neatq run directory with solution.json")
    ap.add_argument("--lanes", type=int, nargs="+",
                    default=[8, 16, 32, 64, 128, 256, 1000])
    ap.add_argument("--networks", type=int, default=500)
    ap.add_argument("--sigma", type=float, default=0.3)
    ap.add_argument("--perturb", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    program, genome, stats = load(args.run_dir)
    print(json.dumps(machine_info()))
    for name, inputs in workloads(program, genome, args.networks, args.sigma,
                                  args.perturb).items():
        _, ref = time_lanes(program, stats, inputs, inputs[0].shape[0], 1)
        for lanes in args.lanes:
            secs, out = time_lanes(program, stats, inputs, lanes, args.repeats)
            same = (np.array_equal(out.success, ref.success)
                    and np.array_equal(out.length, ref.length))
            print(f"{name:10s} B={inputs[0].shape[0]:5d} lanes={lanes:5d} "
                  f"{secs:7.3f} s  steps={int(out.length.sum()):9d}  "
                  f"passed={int(out.success.sum()):4d}  same_outcomes={same}")


if __name__ == "__main__":
    main()

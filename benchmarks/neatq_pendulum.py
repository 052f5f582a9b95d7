"""NEAT+Q pendulum throughput on the thesis workload (pop 1000 × ~100 episodes of 20 s).

    python benchmarks/neatq_pendulum.py                  # one full generation per mode
    python benchmarks/neatq_pendulum.py --episodes 10    # a tenth of the workload
    python benchmarks/neatq_pendulum.py --td-update autodiff --episodes 2

Every mode runs with 1 and with 2 selection groups (``--groups``); the script
asks for one XLA host device per core, so the groups of a CPU run in parallel.

One generation of the thesis run is 100,000 episodes; MATLAB took about 40 min for
it. Each selection mode is timed after compilation; lane utilisation is useful
environment steps / (loop steps × lanes). The last two columns say how far TD
learning moved the weights in that generation (NEAT perturbs them by up to ±2.5).
Success is switched off, so every episode of the budget is played.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# Before JAX starts: one XLA host device per core, so selection groups run in parallel.
import neatq_jax._host_devices  # noqa: F401

# isort: split
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _engine import NoSuccess, pendulum_task, time_generation  # noqa: E402
from _machine import print_machine  # noqa: E402

from neatq_jax import genome as G  # noqa: E402
from neatq_jax import neatq as NQ  # noqa: E402

THESIS_MATLAB_S = 40 * 60.0


def main() -> None:
    """Print one row per selection mode."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pop", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=100,
                        help="episodes per individual (thesis: about 100)")
    parser.add_argument("--lanes", type=int, nargs="+", default=[250, 1000],
                        help="IE lane counts to time")
    parser.add_argument("--groups", type=int, nargs="+", default=[1, 2],
                        help="selection group counts to time")
    parser.add_argument("--td-update", choices=NQ.TD_UPDATES, default="seed")
    args = parser.parse_args()
    for g in args.groups:
        try:
            NQ.EngineConfig(groups=g, lanes=min(args.lanes)).check_groups(args.pop)
        except ValueError as err:
            parser.error(f"--groups: {err}")
    print_machine()
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=args.pop, n_max=12,
                        c_max=40)
    tk = NoSuccess(pendulum_task())  # every episode of the budget is played
    modes = [("uniform", 0)] + [("interval_estimation", n) for n in args.lanes]
    scale = 100 / args.episodes
    print(f"pop {args.pop} x {args.episodes} episodes of 20 s "
          f"({args.pop * args.episodes:,} episodes), td_update {args.td_update}; "
          "thesis MATLAB ~40 min for 100k")
    print(f"{'selection':>20} {'lanes':>6} {'groups':>6} {'devices':>7} "
          f"{'compile s':>9} {'run s':>7} {'M steps/s':>9} {'episodes/s':>10} "
          f"{'util':>5} {'vs 40 min':>9} {'|dw| med':>8} {'|dw| max':>8}")
    for selection, lanes in modes:
        for groups in args.groups:
            qp = NQ.EngineConfig(selection=selection, lanes=lanes, groups=groups,
                                 episodes_per_individual=args.episodes,
                                 td_update=args.td_update)
            r = time_generation(neat, qp, tk)
            full = r["run_s"] * scale
            mesh = NQ.group_mesh(groups)
            print(f"{selection:>20} {qp.num_lanes(args.pop):>6} {groups:>6} "
                  f"{1 if mesh is None else mesh.size:>7} {r['compile_s']:>9.1f} "
                  f"{r['run_s']:>7.2f} {r['env_steps'] / r['run_s'] / 1e6:>9.2f} "
                  f"{r['episodes'] / r['run_s']:>10.0f} {r['utilisation']:>5.3f} "
                  f"{THESIS_MATLAB_S / full:>8.0f}x {r['dw_median']:>8.3f} "
                  f"{r['dw_max']:>8.3f}")
    print("(|dw|: each network's largest weight change by its TD learning in the "
          "generation; median and max over the population)")
    if scale != 1:
        print(f"(the 'vs 40 min' column extrapolates run s x {scale:g} to 100 "
              "episodes per individual)")


if __name__ == "__main__":
    main()

"""NEAT+Q walker: env-steps/s, time per generation and time to a 30 s walk.

    python benchmarks/neatq_walker.py                 # 3 seeds, full thesis settings
    python benchmarks/neatq_walker.py --seeds 0 1 2 3 4 --lanes 100 250

Each seed runs ``neatq train configs/walker_neatq.toml`` in-process (into a temporary
run directory) until the first 30 s episode. The thesis needed 23 generations and
12 h 20 min of MATLAB (about 32 min per generation). Lane utilisation is useful
environment steps / (loop steps × lanes). The reduced-form vs DAE physics speed is
measured side by side by ``benchmarks/walker_physics.py``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

# Before JAX starts: one XLA host device per core, so selection groups run in parallel.
import neatq_jax._host_devices  # noqa: F401

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

from neatq_jax import experiments  # noqa: E402
from neatq_jax.rundir import RunDir  # noqa: E402
from neatq_jax.training import train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
THESIS_S = 12 * 3600 + 20 * 60
THESIS_PER_GEN_S = THESIS_S / 23


def run_seed(seed: int, lanes: int, overrides: list[str]) -> dict:
    """Train one seed to the first 30 s walk; return its summary."""
    cfg, exp = experiments.load(
        ROOT / "configs" / "walker_neatq.toml",
        [f"neatq.lanes={lanes}", *overrides], seed)
    with tempfile.TemporaryDirectory() as tmp:
        return train_config(cfg, exp, RunDir.create(Path(tmp) / "run"))


def main() -> None:
    """Print one row per seed and the median time to solution."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--lanes", type=int, nargs="+", default=[100])
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE")
    args = parser.parse_args()
    print_machine()
    print(f"{'lanes':>5} {'seed':>4} {'solved':>6} {'gen':>4} {'wall s':>7} "
          f"{'s/gen':>6} {'M steps/s':>9} {'util':>5} {'vs 12h20m':>9}")
    for lanes in args.lanes:
        times = []
        for seed in args.seeds:
            s = run_seed(seed, lanes, args.overrides)
            per_gen = (s["wall_time_s"] - s["compile_time_s"]) / s["generations_run"]
            times.append(s["wall_time_s"])
            print(f"{lanes:>5} {seed:>4} {str(s['solved']):>6} "
                  f"{s['generation_solved'] or '-':>4} {s['wall_time_s']:>7.1f} "
                  f"{per_gen:>6.2f} {s['env_steps_per_s'] / 1e6:>9.3f} "
                  f"{s['lane_utilisation']:>5.3f} {THESIS_S / s['wall_time_s']:>8.0f}x")
        med = statistics.median(times)
        print(f"{lanes:>5} median time to solution {med:.1f} s "
              f"(range {min(times):.1f}-{max(times):.1f} s) -> {THESIS_S / med:.0f}x "
              f"the thesis' 12 h 20 min (thesis: {THESIS_PER_GEN_S:.0f} s/generation)")


if __name__ == "__main__":
    main()

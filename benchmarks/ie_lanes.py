"""Vectorised interval estimation vs the listing's sequential IE (lanes = 1).

    python benchmarks/ie_lanes.py                  # pop 100 x 10 episodes, 3 seeds

One NEAT+Q pendulum generation from the same initial population and key, played
with 1 lane (exactly the listing's sequential IE), then with 10 and 25 lanes. For
each it prints how the episode allocation and the fitness ranking agree with the
sequential run, and the wall time after compilation.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _engine import NoSuccess, pendulum_task, time_generation  # noqa: E402

from neatq_jax import genome as G  # noqa: E402
from neatq_jax import neatq as NQ  # noqa: E402


def _rank(x: np.ndarray) -> np.ndarray:
    """Ranks of ``x`` (0 = smallest)."""
    return np.argsort(np.argsort(x))


def main() -> None:
    """Print one line per (seed, lane count)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pop", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--lanes", type=int, nargs="+", default=[10, 25])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=args.pop, n_max=12, c_max=40)
    tk = NoSuccess(pendulum_task())
    for seed in args.seeds:
        runs = {}
        for lanes in (1, *args.lanes):
            cfg = NQ.EngineConfig(lanes=lanes, episodes_per_individual=args.episodes)
            r = time_generation(neat, cfg, tk, seed=seed)
            res = r["result"]
            runs[lanes] = (np.asarray(res.episodes), np.asarray(res.fitness),
                           r["run_s"])
        e1, f1, t1 = runs[1]
        for lanes in args.lanes:
            e, f, t = runs[lanes]
            rho = np.corrcoef(_rank(e1), _rank(e))[0, 1]
            top = len(set(np.argsort(-f1)[:10]) & set(np.argsort(-f)[:10]))
            print(f"seed {seed}, {lanes} lanes vs sequential: episode-count rank "
                  f"correlation {rho:.2f}, top-10 fitness overlap {top}/10, best "
                  f"fitness {f.max():.2f} vs {f1.max():.2f}, most episodes to one "
                  f"individual {e.max()} vs {e1.max()}, {t:.1f} s vs {t1:.1f} s")


if __name__ == "__main__":
    main()

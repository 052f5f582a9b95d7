"""What checkpointing costs: the time of a save and the size on disk of a checkpoint.

    python benchmarks/checkpoint.py   # tabular 4 learners, walker pop 500 and 10,000

For each trainer state (the experiment's own, after its first step, so tables and
genomes hold real values, which matters to the compressed size) it saves
``--saves`` checkpoints into a temporary run directory, as the training loop does,
and reports the median save time and the bytes of one
checkpoint directory. A walker generation takes seconds, so the save time is also
given as a share of one.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

from neatq_jax import experiments  # noqa: E402
from neatq_jax.checkpoint import Checkpointer  # noqa: E402
from neatq_jax.rundir import RunDir  # noqa: E402

CASES = {
    "tabular, 4 learners": ("pendulum_qtable", []),
    "walker, pop 500": ("walker_neatq_thesis", []),
    "walker, pop 10,000": ("walker_neatq_thesis", [
        "neat.pop_size=10000", "neat.s_max=64", "neatq.episodes_per_individual=1"]),
}


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def measure(config: str, overrides: list[str], saves: int) -> dict[str, float]:
    """Median seconds of a save and bytes of one checkpoint of the config's state."""
    cfg, exp = experiments.load(config, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        run = RunDir.create(Path(tmp) / "run")
        program = exp.program(cfg, run)
        state, _ = program.run_step(program.initial_state(), 1)
        times = []
        with Checkpointer(run, cfg, keep=saves + 1) as ckpt:
            for step in range(1, saves + 1):
                t0 = time.perf_counter()
                ckpt.save(step, state, wall_time_s=0.0, force=True)
                times.append(time.perf_counter() - t0)
        size = _size(run.path / "checkpoints" / "1")
    return {"save_s": statistics.median(times), "bytes": size}


def main() -> None:
    """Print one row per trainer state."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--saves", type=int, default=5)
    args = parser.parse_args()
    if args.saves < 1:
        parser.error("--saves must be at least 1")
    print_machine()
    print(f"{'state':>20} {'save s (median)':>16} {'size':>10}")
    for name, (config, overrides) in CASES.items():
        r = measure(config, overrides, args.saves)
        print(f"{name:>20} {r['save_s']:>16.3f} {r['bytes'] / 1e6:>8.2f} MB")


if __name__ == "__main__":
    main()

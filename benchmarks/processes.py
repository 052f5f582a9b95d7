"""One run as 1 and as N local processes (jax.distributed, gloo): generation times.

    python benchmarks/processes.py                      # walker thesis config, 1 and 2
    python benchmarks/processes.py --config pendulum_neatq_thesis --generations 3

Each variant is ``neatq train CONFIG --processes N`` in fresh processes (the same
``groups``, so the runs are bit-identical), with a shared warm compilation cache
after a first untimed run. Reported: the median wall time of a generation after
the first (``metrics.jsonl``'s ``wall_time_s`` differences), whether the records
match the one-process run, and the whole command's wall time. On one machine the
processes share its cores, so this measures the cost of the exchange, not a gain.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import own_cache_env, print_machine  # noqa: E402


def _train(config: str, out: Path, processes: int, sets: list[str],
           env: dict[str, str]) -> float:
    """``neatq train`` as ``processes`` processes; its wall time in seconds."""
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", config, "--out", str(out),
           "--quiet", "--no-report", "--processes", str(processes)]
    for item in sets:
        cmd += ["--set", item]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def _records(run: Path) -> tuple[list[float], list[dict]]:
    """Wall time at the end of each generation, and the records without it."""
    summary = json.loads((run / "summary.json").read_text())
    wall = set(summary["wall_time_fields"])
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return ([r["wall_time_s"] for r in lines],
            [{k: v for k, v in r.items() if k not in wall} for r in lines])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="walker_neatq_thesis")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--generations", type=int, default=6)
    parser.add_argument("--set", dest="sets", action="append", default=[])
    args = parser.parse_args()
    print_machine()
    # Short enough not to solve (the thesis walker solves after 8+ generations).
    sets = [f"neatq.generations={args.generations}", *args.sets]
    with tempfile.TemporaryDirectory(prefix="neatq-processes-") as tmp:
        env = {**own_cache_env(), "NEATQ_CACHE_DIR": str(Path(tmp) / "xla")}
        rows, reference = [], None
        for n in args.processes:
            _train(args.config, Path(tmp) / f"warm{n}", n, sets, env)  # compiles
            total = _train(args.config, Path(tmp) / f"p{n}", n, sets, env)
            walls, records = _records(Path(tmp) / f"p{n}")
            reference = records if reference is None else reference
            gens = [b - a for a, b in zip(walls, walls[1:], strict=False)]
            rows.append((n, statistics.median(gens), total, records == reference))
    print(f"\n{args.config}, {args.generations} generations, sets {sets}")
    print("| processes | median generation s | command s | records equal to 1 |")
    print("|---|---|---|---|")
    base = rows[0][1]
    for n, gen, total, same in rows:
        print(f"| {n} | {gen:.2f} ({gen / base:.2f}×) | {total:.1f} | {same} |")


if __name__ == "__main__":
    main()

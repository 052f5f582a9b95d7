"""When do robust frozen walkers appear in a run? A census per generation (issue #13)

    python benchmarks/robust_census.py configs/walker_neatq_robust.toml --seed 4 \\
        --generations 60 --starts 20 [--set section.key=value ...] [--out DIR] \\
        [--force] [--unlearned]

Not a timing. Trains the config as ``neatq train CONFIG --seed N`` does (the same
generations, decisions and solution), and after each generation's greedy test
plays *every* individual's learned network, frozen and greedy, from ``--starts``
perturbed starts at the greedy test's scale (a draw of its own, so the run's
decisions are untouched). The greedy test plays only the networks that walk from
the standard start; this shows how robust the rest of the population is. Prints
one line per generation: how many networks walk from at least 30, 50 and 60 % of
the starts, the best rate, how many walk 30 s from the standard start, and
whether the best-rated network is one of them. Writes the lines as JSON to
``--out``/census.jsonl beside the run.

``--unlearned`` takes another census instead: did this generation's TD learning
make its frozen walkers? It plays every individual's network as it was *before*
the generation's learning (its genome's weights), frozen and greedy, from the
greedy test's own standard starts, and counts the networks that walk before
learning, after it (the greedy test's walks), both, and only after; how many of
the networks that passed the test walked only after; and whether the one the run
saves walked before.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

# Before JAX starts: one XLA host device per core, so selection groups run in parallel.
import neatq_jax._host_devices  # noqa: F401

# isort: split
import jax
import numpy as np

from neatq_jax import config as C
from neatq_jax import experiments
from neatq_jax.experiments import neatq_program as NP
from neatq_jax.rundir import RunDir
from neatq_jax.training import train_config

THRESHOLDS = (0.3, 0.5, 0.6)
CENSUS_KEY = 0xCE25  # folded into the generation key: not a key the run draws


def census(program: NP.NeatQProgram, pop: Any, res: Any, gen: int, stats: Any,
           test: dict[str, Any], starts: int) -> dict[str, Any]:
    """Every network's rate from ``starts`` perturbed starts, with the greedy
    test's standard-start walks and passes, as :func:`summarise`'s record."""
    key = jax.random.fold_in(program._gen_key(gen), CENSUS_KEY)
    everyone = np.arange(pop.node_kind.shape[0])
    rate, _ = program._robust_rates(pop, res, everyone, starts, key, stats)
    return summarise(gen, rate, test["walks"], test["passed"])


def unlearned_census(program: NP.NeatQProgram, pop: Any, res: Any, gen: int,
                     stats: Any, test: dict[str, Any]) -> dict[str, Any]:
    """Walkers before and after the generation's learning, from the greedy test's
    standard starts: the unlearned networks are the genomes' own weights."""
    out = program._frozen_test(pop.node_kind, NP._iters(pop), NP._dense(pop),
                               test["keys"], program.setup.standard, stats)
    return count_walkers(gen, np.asarray(out["success"]).all(-1), test["walks"],
                         test["passed"], np.asarray(res.score))


def count_walkers(gen: int, before: np.ndarray, after: np.ndarray, passed: np.ndarray,
                  score: np.ndarray) -> dict[str, Any]:
    """One generation's record from each network's frozen walk before and after its
    learning ``[P]`` (bool), the greedy test's pass ``[P]`` and NEAT's score
    ``[P]``; ``saved_walked_unlearned``: whether the network the run saves
    walked before learning (None if none passed)."""
    before, after = np.asarray(before, bool), np.asarray(after, bool)
    passed = np.asarray(passed, bool)
    saved = NP.saved_individual(passed, score)
    return {"generation": gen, "walk_unlearned": int(before.sum()),
            "walk_learned": int(after.sum()), "walk_both": int((before & after).sum()),
            "walk_only_learned": int((after & ~before).sum()),
            "passed_test": int(passed.sum()),
            "passed_only_learned": int((passed & ~before).sum()),
            "saved_walked_unlearned": bool(before[saved]) if passed.any() else None}


def summarise(gen: int, rate: np.ndarray, walks: np.ndarray, passed: np.ndarray
              ) -> dict[str, Any]:
    """One generation's record from each network's perturbed-start rate ``[P]``,
    its standard-start walk ``[P]`` (bool) and the greedy test's pass ``[P]``."""
    rate, walks = np.asarray(rate), np.asarray(walks, bool)
    best = int(np.argmax(rate))
    return {"generation": gen, **{f"at_least_{t:g}": int((rate >= t).sum())
                                  for t in THRESHOLDS},
            "best_rate": float(rate[best]), "standard_walkers": int(walks.sum()),
            "best_rated_walks": bool(walks[best]),
            "passed_test": int(np.asarray(passed).sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="a NEAT+Q config with success = 'greedy'")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--starts", type=int, default=20, help="perturbed starts")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="runs/robust_census")
    ap.add_argument("--force", action="store_true",
                    help="replace the run that --out already holds")
    ap.add_argument("--unlearned", action="store_true",
                    help="count walkers before and after each generation's learning")
    args = ap.parse_args()
    if args.generations < 1 or args.starts < 1:
        sys.exit("robust_census.py: error: --generations and --starts must be >= 1")
    try:
        cfg, exp = experiments.load(
            args.config, [*args.overrides, f"neatq.generations={args.generations}"],
            args.seed)
    except C.ConfigError as err:
        sys.exit(f"robust_census.py: error: {err}")
    if cfg["neatq"].get("success") != "greedy":
        sys.exit("robust_census.py: error: needs neatq.success = 'greedy'")
    out = Path(args.out)
    if (out / "config.toml").exists() and not args.force:
        sys.exit(f"robust_census.py: error: --out {out} already holds a run; "
                 "use --force to replace it")
    try:
        run = RunDir.create(out, force=args.force)
    except C.ConfigError as err:  # another run there, or a live process on it
        sys.exit(f"robust_census.py: error: {err}")
    run.write_config(cfg)
    with (out / "census.jsonl").open("w") as lines:
        summary = train_with_census(cfg, exp, run, lines, args.starts,
                                    args.unlearned)
    print(f"solved: {summary.get('solved')}, generation "
          f"{summary.get('generation_solved')}, {summary.get('wall_time_s'):.0f} s "
          "(with the census' own episodes)")


def train_with_census(cfg: C.Config, exp: Any, run: RunDir, lines: Any, starts: int,
                      unlearned: bool = False) -> dict[str, Any]:
    """``train_config`` with a census after each greedy test, written to ``lines``
    (:func:`unlearned_census` if ``unlearned``, else :func:`census`)."""
    greedy_test = NP.NeatQProgram._greedy_test

    def counted(program, pop, res, gen, stats):
        test = greedy_test(program, pop, res, gen, stats)
        rec = (unlearned_census(program, pop, res, gen, stats, test) if unlearned else
               census(program, pop, res, gen, stats, test, starts))
        lines.write(json.dumps(rec) + "\n")
        lines.flush()
        print("  ".join(f"{k} {v}" for k, v in rec.items()), flush=True)
        return test

    NP.NeatQProgram._greedy_test = counted
    try:
        return train_config(cfg, exp, run)
    finally:
        NP.NeatQProgram._greedy_test = greedy_test


if __name__ == "__main__":
    main()

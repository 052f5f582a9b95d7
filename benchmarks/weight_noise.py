"""How wide is a saved network's basin in weight space? (issue #13)

    python benchmarks/weight_noise.py RUN_DIR [RUN_DIR ...]
    python benchmarks/weight_noise.py RUN_DIR --copies 2000 --sigma 0.003 0.03 0.3
    python benchmarks/weight_noise.py A B C --labels solved solved unsolved \
        --plot basins.png

Plays ``--copies`` copies of each run's saved network (``solution.json``: the
solution, or an unsolved run's best network), frozen and greedy from the task's
standard start, each with Gaussian noise of standard deviation σ added to every
enabled link's weight, and prints for each σ how many copies still meet the
task's test and their median episode return. The episodes are those of the
run's greedy test (its frozen program): an episode ends when it meets the test, so
a succeeding copy's return is its return up to then. The row ``base`` is the saved
network itself; σ = 0 replays it in every copy.

A network whose copies keep succeeding at some σ sits in a basin of that width;
one whose copies fail at tiny σ is a knife edge: its success (or near success)
hinges on a trajectory that any other weights leave. docs/results.md, "NEAT+Q
pendulum", compares the pendulum's solutions with its unsolved runs' best
networks this way. ``--plot`` draws each network's share of copies that succeed
against σ, one line per run, coloured by its ``--labels`` entry (by default
whether the saved network itself succeeds).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

# Before JAX starts: one XLA host device per core.
import neatq_jax._host_devices  # noqa: F401

# isort: split
import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import experiments
from neatq_jax import genome as G
from neatq_jax.experiments import artefacts
from neatq_jax.rundir import RunDir

DEFAULT_SIGMAS = (0.003, 0.01, 0.03, 0.1, 0.3)


@partial(jax.jit, static_argnums=(3,))
def noisy_copies(key: jax.Array, genome: G.Genome, sigma: jax.Array, copies: int
                 ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Dense weights ``[copies, N, N]`` of ``genome`` with N(0, σ²) noise on its
    enabled links (copy 0 noise-free), its node kinds ``[copies, N]`` and its
    relaxation caps ``[copies]``."""
    def rep(x):
        return jnp.broadcast_to(x, (copies, *x.shape))

    w = rep(G.dense_weights(genome))
    noise = sigma * jax.random.normal(key, w.shape, w.dtype)
    weights = jnp.where(w != 0.0, w + noise, w).at[0].set(w[0])
    return weights, rep(genome.node_kind), rep(G.max_iterations(genome))


def basin(run_dir: str, sigmas: tuple[float, ...], copies: int) -> list[dict]:
    """One row per σ (and ``base``) for the saved network of ``run_dir``."""
    if not (Path(run_dir) / "config.toml").is_file():
        raise C.ConfigError(f"{run_dir}: not a run directory (no config.toml)")
    run = RunDir(Path(run_dir))
    cfg, exp = experiments.load(run.file("config.toml"))
    if exp.setup is None:
        raise C.ConfigError(f"{run_dir}: a {cfg['task']} run holds no NEAT+Q network")
    program = exp.program(cfg, run)
    data = artefacts.read_network(run)
    genome = artefacts.genome_of(data, program.neat, run)
    stats = artefacts.stats_of(data, program.spec.n_obs)
    # The evaluation's greedy episode's key (its start is the task's standard one).
    judge = artefacts.eval_key(cfg["seed"], artefacts.EXPLORING_KEY)
    keys = jnp.repeat(jax.random.split(judge, artefacts.EXPLORING_EPISODES + 1)[:1],
                      copies, axis=0)
    rows = []
    for row, sigma in enumerate((0.0, *sigmas)):
        w, kinds, iters = noisy_copies(jax.random.key(row), genome,
                                       jnp.float32(sigma), copies)
        out = jax.device_get(artefacts._frozen(
            w, kinds, iters, keys, program.frozen, program.setup.standard,
            program.hp, stats))
        won, ret = np.asarray(out.success), np.asarray(out.ret)
        if row == 0:
            rows.append({"sigma": "base", "succeed": bool(won[0]),
                         "return": float(ret[0])})
            continue
        rows.append({"sigma": sigma, "succeed": int(won[1:].sum()),
                     "of": copies - 1, "median_return": float(np.median(ret[1:]))})
    return rows


def plot(results: list[tuple[str, list[dict]]], path: Path) -> None:
    """Share of succeeding copies against σ (log scale), one line per run, one
    colour per label (``results``: label and :func:`basin` rows of each run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(label for label, _ in results))
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = {label: palette[i % len(palette)] for i, label in enumerate(labels)}
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for label, rows in results:
        sigma = [r["sigma"] for r in rows[1:] if r["sigma"] > 0]
        share = [r["succeed"] / r["of"] for r in rows[1:] if r["sigma"] > 0]
        ax.plot(sigma, share, "o-", color=colours[label], alpha=0.6, lw=1.2, ms=3)
    for label in labels:
        count = sum(lab == label for lab, _ in results)
        ax.plot([], [], "o-", color=colours[label], label=f"{label} ({count})")
    ax.set_xscale("log")
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("weight noise σ (on every enabled link)")
    ax.set_ylabel("share of noisy copies that meet the test")
    copies = {r["of"] for _, rows in results for r in rows[1:]}
    ax.set_title(f"Saved networks played frozen, {'/'.join(map(str, sorted(copies)))}"
                 " noisy copies per σ", fontsize=10)
    # Below the axes: inside, it hides the lines near share 1 or 0.
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    parser.add_argument("--copies", type=int, default=2000,
                        help="noisy copies per σ (default 2000)")
    parser.add_argument("--sigma", type=float, nargs="+", default=DEFAULT_SIGMAS,
                        help="noise standard deviations (default %(default)s)")
    parser.add_argument("--labels", nargs="+", metavar="LABEL",
                        help="one label per RUN_DIR, for --plot's colours")
    parser.add_argument("--plot", type=Path, metavar="FILE",
                        help="draw the shares of succeeding copies against σ")
    args = parser.parse_args()
    if args.copies < 1 or min(args.sigma) < 0:
        parser.error("--copies must be >= 1 and every --sigma >= 0")
    if args.labels and len(args.labels) != len(args.run_dirs):
        parser.error(f"--labels: {len(args.labels)} labels for "
                     f"{len(args.run_dirs)} run directories")
    if args.plot and not args.plot.parent.is_dir():
        parser.error(f"--plot: no directory {args.plot.parent}")
    results = []
    for i, run_dir in enumerate(args.run_dirs):
        try:
            rows = basin(run_dir, tuple(args.sigma), args.copies + 1)
        except C.ConfigError as err:
            print(f"weight_noise.py: error: {err}", file=sys.stderr)
            return 2
        base = rows[0]
        label = args.labels[i] if args.labels else (
            "solution" if base["succeed"] else "unsolved run's best")
        results.append((label, rows))
        print(f"{run_dir}: saved network {'succeeds' if base['succeed'] else 'fails'}"
              f" (return {base['return']:.4g})")
        for r in rows[1:]:
            print(f"  σ = {r['sigma']:g}: {r['succeed']} of {r['of']} copies succeed,"
                  f" median return {r['median_return']:.4g}")
    if args.plot:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())

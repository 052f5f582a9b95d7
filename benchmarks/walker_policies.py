"""Can a frozen walker network walk from most perturbed starts? (issue #13)

    neatq train walker_neatq --out runs/w0          # a frozen walker, seed 0
    python benchmarks/walker_policies.py runs/w0    # search its weights directly

NEAT+Q's frozen walkers walk 30 s from the standard start but from few perturbed
ones (angles ±0.05 rad, rates ±0.1 rad/s). This script asks whether that is the
search's limit or the network's: it takes the run's saved network (its topology
and weights) and searches its weights directly for robustness, with no NEAT and
no TD. An evolution strategy (OpenAI-ES: antithetic Gaussian perturbations of
width σ on the enabled links, centred ranks, Adam steps): each generation every
perturbation plays greedy, frozen episodes from the same ``--starts`` fresh
perturbed starts and from the standard one; its fitness is the mean of the time
walked from the standard start and the mean time walked from the perturbed ones
(a 30 s walk counts 30 s). The training starts are drawn from their own key, so
the final test — the 100 perturbed starts of ``neatq evaluate RUN_DIR --perturb
100``, and the standard start — is on starts the search never saw.

Prints, per generation, how the current weights did on that generation's starts,
and at the end the held-out rates before and after.

With ``--save OUT`` the searched weights become ``OUT/solution.json`` (with the
run's config), so ``neatq evaluate OUT --perturb 1000`` can judge them on more
starts than the search's final test.

    python benchmarks/walker_policies.py runs/w0 --batches 1 2 49

only plays the saved network from the standard start as a batch of 1, 2 and 49
copies: XLA compiles a batch of one to scalar code that rounds differently, and a
frozen walk can hinge on that last bit.

    python benchmarks/walker_policies.py runs/w0 --scales 2e-5 2e-3 1 --starts 32

only plays it from 32 starts perturbed by 2·10⁻⁵, 2·10⁻³ and 1 × evaluate's
perturbation: a walk that a 1 µrad nudge ends is a lucky trajectory, not a gait.
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

from neatq_jax import experiments
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import artefacts, neatq_program
from neatq_jax.rundir import RunDir

SEARCH_KEY = 0x5EA7C4  # the training starts' key, apart from the evaluation's


def load(run_dir: str):
    """The run's program and its saved network: ``(program, genome, stats)``."""
    if not (Path(run_dir) / "solution.json").is_file():
        raise SystemExit(f"{run_dir}: no saved network there (solution.json)")
    run = RunDir(Path(run_dir))
    cfg, exp = experiments.load(run.file("config.toml"))
    if cfg["task"] != "walker_neatq":
        raise SystemExit(f"{run_dir}: a walker_neatq run is needed, not {cfg['task']}")
    program = exp.program(cfg, run)
    data = artefacts.read_network(run)
    genome = artefacts.genome_of(data, program.neat, run)
    return program, genome, artefacts.stats_of(data, program.spec.n_obs)


def make_judge(program, genome, stats):
    """``judge(ws [B, N, N], keys [K]) -> (perturbed success [B, K], steps walked
    [B, K], standard-start steps [B], its success [B])``, every episode frozen and
    greedy."""
    kind, iters = genome.node_kind, G.max_iterations(genome)
    fz, hp = program.frozen, program.hp

    def outcomes(ws, keys, params):
        b = ws.shape[0]
        return NQ.frozen_outcomes(
            ws, jnp.broadcast_to(kind, (b, *kind.shape)),
            jnp.broadcast_to(iters, (b,)), keys, fz, params, hp, stats)

    @jax.jit
    def judge(ws, keys):
        b, k = ws.shape[0], keys.shape[0]
        rep = jnp.repeat(ws, k, axis=0)
        out = outcomes(rep, jnp.tile(keys, b), program.setup.perturbed)
        std = outcomes(ws, jnp.tile(keys[:1], b), program.setup.standard)
        return (out.success.reshape(b, k), out.length.reshape(b, k), std.length,
                std.success)

    return judge


@partial(jax.jit, static_argnums=3)
def perturbations(mask: jax.Array, key: jax.Array, sigma: float, pairs: int
                  ) -> jax.Array:
    """Antithetic perturbations ``[2 · pairs, N, N]`` of width ``sigma``, zero off
    ``mask``."""
    eps = jnp.where(mask, jax.random.normal(key, (pairs, *mask.shape)), 0.0)
    return jnp.concatenate([eps, -eps]) * sigma


def centred_ranks(fitness: jax.Array) -> jax.Array:
    """Fitness ``[B]`` as ranks spread evenly over [−0.5, 0.5] (ties: by order)."""
    ranks = jnp.argsort(jnp.argsort(fitness)).astype(jnp.float32)
    return ranks / (fitness.shape[0] - 1) - 0.5


def es_direction(eps: jax.Array, fitness: jax.Array, sigma: float) -> jax.Array:
    """OpenAI-ES's ascent direction ``[N, N]`` from perturbations ``eps [B, N, N]``
    and their fitness ``[B]``."""
    return jnp.tensordot(centred_ranks(fitness), eps, 1) / (eps.shape[0] * sigma)


def held_out(judge, w, program, batch: int, n: int = 100):
    """Success rates of ``w`` from ``neatq evaluate --perturb n``'s starts and from
    the standard start, ``w`` evaluated as a batch of ``batch`` copies: a frozen
    walk can hinge on the last bits of the arithmetic, and a batch of one compiles
    to other code (scalar) than the search's batches."""
    keys = jax.random.split(artefacts.eval_key(program.cfg["seed"],
                                               artefacts.PERTURBED_KEY), n)
    won, _, _, std = jax.device_get(judge(jnp.broadcast_to(w, (batch, *w.shape)),
                                          keys))
    return float(won[0].mean()), bool(std[0])


def batch_outcomes(judge, w, program, batches: list[int]) -> None:
    """Print the standard start's outcome of ``w`` played as a batch of each size
    (every copy in a batch plays the same episode, with the same result)."""
    dt = program.setup.standard.physics.dt
    key = jax.random.split(jax.random.key(SEARCH_KEY), 1)
    for b in batches:
        _, _, steps, won = jax.device_get(judge(jnp.broadcast_to(w, (b, *w.shape)),
                                                key))
        print(f"  batch of {b}: standard start {'walks' if won[0] else 'falls'} "
              f"({steps[0] * dt:.2f} s)")


def scale_outcomes(program, genome, stats, scales: list[float], starts: int
                   ) -> None:
    """Print the saved network's success rate from ``starts`` perturbed starts at
    each of ``scales`` × evaluate's perturbation: ``neatq evaluate --perturb
    STARTS --perturb-scale S`` for each S (the same draws, scaled)."""
    for scale in scales:
        params = neatq_program.scaled_starts(program.setup.perturbed, scale)
        rate = artefacts.perturbed(genome, program, stats, starts, params)
        angle, speed = params.start_noise
        print(f"  scale {scale:g} (±{angle:.2g} rad, ±{speed:.2g} rad/s): walked 30 s "
              f"from {rate['success_rate']:.0%} of {starts} starts", flush=True)


def save_network(run: RunDir, program, genome, stats, w: jax.Array, source: str,
                 note: str) -> None:
    """Make the fresh run directory ``run`` hold the source run's config and the
    searched weights ``w [N, N]`` as its ``solution.json``, so that ``neatq
    evaluate`` judges them on its own."""
    run.write_config(program.cfg)
    searched = G.write_back_weights(genome, w)
    data = artefacts.network_json(searched, program, solved=True,
                                  generation=0, score=None, stats=stats)
    run.write_json("solution.json", {**data, "searched_from": source,
                                     "searched_by": note})
    print(f"saved the searched network: {run.path} (neatq evaluate {run.path} "
          "--perturb 100)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", help="a solved walker_neatq run directory")
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--pairs", type=int, default=24,
                    help="antithetic perturbation pairs per generation")
    ap.add_argument("--starts", type=int, default=24,
                    help="fresh perturbed starts per generation")
    ap.add_argument("--sigma", type=float, default=0.05, help="perturbation width")
    ap.add_argument("--lr", type=float, default=0.02, help="Adam's step size")
    ap.add_argument("--batches", type=int, nargs="+", metavar="B",
                    help="only play the saved network from the standard start as "
                         "a batch of each size B, and stop")
    ap.add_argument("--save", metavar="DIR",
                    help="write the searched network to a new run directory DIR "
                         "(the run's config, the weights as solution.json)")
    ap.add_argument("--scales", type=float, nargs="+", metavar="S",
                    help="only play the saved network from --starts starts "
                         "perturbed by S × evaluate's perturbation, for each S, "
                         "and stop")
    args = ap.parse_args()
    if args.scales and min(args.scales) <= 0:
        raise SystemExit(f"--scales: each must be > 0, got {min(args.scales)}")
    program, genome, stats = load(args.run_dir)
    if args.scales:
        print(f"{args.run_dir}: the saved network, frozen and greedy")
        scale_outcomes(program, genome, stats, args.scales, args.starts)
        return
    judge = make_judge(program, genome, stats)
    w = G.dense_weights(genome)
    out = None
    if args.save and not args.batches:  # before the search: a taken one fails now
        if Path(args.save).exists():
            raise SystemExit(f"--save: {args.save} exists; give a new directory")
        out = RunDir.create(args.save, label="--save")
    if args.batches:
        print(f"{args.run_dir}: the saved network, frozen and greedy")
        batch_outcomes(judge, w, program, args.batches)
        return
    mask = NQ.enabled_mask(genome)
    batch = 2 * args.pairs + 1
    before = held_out(judge, w, program, batch)
    print(f"{args.run_dir}: {int(mask.sum())} links; held out before: "
          f"{before[0]:.0%} of 100 perturbed starts, standard start "
          f"{'walks' if before[1] else 'falls'}", flush=True)
    key = jax.random.key(SEARCH_KEY)
    dt = program.setup.perturbed.physics.dt
    adam = optax.adam(args.lr)
    opt = adam.init(w)
    t0 = time.perf_counter()
    for gen in range(1, args.generations + 1):
        k_start, k_noise = jax.random.split(jax.random.fold_in(key, gen))
        eps = perturbations(mask, k_noise, args.sigma, args.pairs)
        cands = jnp.concatenate([w[None], w + eps])
        won, steps, std_steps, _ = judge(cands, jax.random.split(k_start, args.starts))
        walked = steps.mean(1) * dt
        fitness = 0.5 * (walked + std_steps * dt)
        step, opt = adam.update(-es_direction(eps, fitness[1:], args.sigma), opt)
        w = optax.apply_updates(w, step)
        print(f"  generation {gen}: {int(won[0].sum())}/{args.starts} perturbed "
              f"starts walked, {float(walked[0]):.1f} s on average, standard start "
              f"{float(std_steps[0] * dt):.1f} s ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    after = held_out(judge, w, program, batch)
    print(f"held out after {args.generations} generations: {after[0]:.0%} of 100 "
          f"perturbed starts, standard start {'walks' if after[1] else 'falls'}")
    if out is not None:
        save_network(out, program, genome, stats, w, args.run_dir,
                     f"walker_policies.py --generations {args.generations} --pairs "
                     f"{args.pairs} --starts {args.starts} --sigma {args.sigma} "
                     f"--lr {args.lr}")


if __name__ == "__main__":
    main()

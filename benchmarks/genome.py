"""Benchmark of the padded NEAT core (issue 3): forward pass, reproduction, XOR.

Prints machine info, then
  1. forward-pass throughput at walker sizes (8 inputs, 6 outputs, N_max 24,
     C_max 96, a few hidden nodes), P = 1000, in networks × evaluations per second;
  2. `tell` (one whole reproduction step) per generation at P = 500, 1000, 10,000;
  3. one whole XOR generation (evaluation + reproduction) at P = 150 and 1000, ours
     beside neat-python 2.0's (if `import neat` works), measured in the same run.

All timings are post-compile medians. Run: python benchmarks/genome.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from neatq_jax import genome as G
from neatq_jax.experiments.xor import XOR_INPUTS, XOR_TARGETS, xor_fitness

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import print_machine  # noqa: E402

WALKER = G.NeatParams(n_inputs=8, n_outputs=6, pop_size=1000, n_max=24, c_max=96)
XOR = G.NeatParams(n_inputs=2, n_outputs=1, pop_size=150, n_max=24, c_max=64)


def timings(fn: Callable[[], object], repeats: int) -> list[float]:
    """Wall times of `fn()` (blocked until ready) after one warm-up call."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return times


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median of `timings`."""
    return statistics.median(timings(fn, repeats))


def grown_state(params: G.NeatParams, generations: int = 10) -> G.NeatState:
    """A state whose genomes gained a few hidden nodes (random fitness)."""
    grow = params.replace(p_add_node=0.2, p_add_conn=0.3)
    state = G.init(jax.random.key(0), params)
    for g in range(generations):
        fitness = jax.random.uniform(jax.random.key(g), (params.pop_size,))
        state, _ = G.tell(state, fitness, None, grow)
    return state


def bench_forward(repeats: int) -> None:
    """Forward throughput of P = 1000 walker-sized networks."""
    p = WALKER
    pop = G.ask(grown_state(p))
    hidden = np.asarray(G.num_hidden(pop))
    genes = np.asarray(G.num_genes(pop))
    print(
        f"\n[forward] P={p.pop_size}, N_max={p.n_max}, C_max={p.c_max}; hidden nodes "
        f"mean {hidden.mean():.2f} (max {hidden.max()}), genes mean {genes.mean():.1f}"
    )
    key = jax.random.key(1)
    x1 = jax.random.uniform(key, (p.pop_size, p.n_inputs), minval=-1.0, maxval=1.0)
    one = jax.jit(jax.vmap(lambda g, x: G.forward(g, x, p)))
    t = median_time(lambda: one(pop, x1), repeats)
    print(f"  forward, 1 input per network:  {t * 1e3:7.3f} ms  -> "
          f"{p.pop_size / t / 1e6:6.3f} M network-evals/s")  # fmt: skip
    w = jax.jit(jax.vmap(G.dense_weights))(pop)
    cap = G.max_iterations(pop)
    relax = jax.jit(jax.vmap(G.relax))
    iters = np.asarray(relax(w, pop.node_kind, x1, cap)[1])
    act = jax.jit(jax.vmap(G.activate))
    t = median_time(lambda: act(w, pop.node_kind, x1, cap), repeats)
    print(f"  activate, W prebuilt:          {t * 1e3:7.3f} ms  -> "
          f"{p.pop_size / t / 1e6:6.3f} M network-evals/s; relaxation iterations "
          f"mean {iters.mean():.1f}, max {iters.max()}")  # fmt: skip
    # A vmapped while_loop runs until its slowest lane has converged, so a batch
    # costs (max iterations over the batch) × (per-iteration cost of the batch).
    many = jax.jit(jax.vmap(jax.vmap(G.relax, (None, None, 0, None)), (0, 0, 0, 0)))
    for batch in (16, 64):
        xb = jax.random.uniform(key, (p.pop_size, batch, p.n_inputs), minval=-1.0)
        iters = np.asarray(many(w, pop.node_kind, xb, cap)[1])
        t = median_time(lambda xb=xb: many(w, pop.node_kind, xb, cap), repeats)
        print(f"  activate, {batch:3d} inputs per network: {t * 1e3:7.3f} ms  -> "
              f"{p.pop_size * batch / t / 1e6:6.3f} M network-evals/s; iterations "
              f"mean {iters.mean():.1f}, max {iters.max()}")  # fmt: skip


def bench_tell(sizes: list[int], repeats: int) -> None:
    """Reproduction (`tell`) time per generation."""
    print("\n[reproduction] tell() per generation, walker sizes, post-compile")
    per = {}
    for n in sizes:
        p = WALKER.replace(pop_size=n)
        state = grown_state(p, generations=6)
        fitness = jax.random.uniform(jax.random.key(5), (n,))
        k = jax.random.key_data(jax.random.key(6))
        ts = timings(lambda p=p, s=state, f=fitness, k=k: G.tell(s, f, k, p), repeats)
        t = per[n] = statistics.median(ts)
        hidden = float(np.mean(np.asarray(G.num_hidden(state.population))))
        print(f"  P={n:6d}: median {t * 1e3:8.2f} ms, best {min(ts) * 1e3:8.2f} ms "
              f"({t / n * 1e6:6.2f} µs/genome, mean hidden {hidden:.2f})")  # fmt: skip
    if len(per) > 1:
        lo, hi = min(per), max(per)
        ratio = per[hi] / per[lo]
        print(f"  scaling P {lo} -> {hi}: time x{ratio:.1f} for P x{hi / lo:.0f}")


def ours_xor_generation(pop_size: int, generations: int) -> float:
    """Median wall time of one XOR generation (fitness + tell) in neatq_jax."""
    p = XOR.replace(pop_size=pop_size)
    fit = jax.jit(lambda pop: xor_fitness(pop, p)[0])
    state = G.init(jax.random.key(0), p)
    times = []
    for g in range(generations + 2):
        t = time.perf_counter()
        state, metrics = G.tell(state, fit(G.ask(state)), None, p)
        jax.block_until_ready(metrics)
        if g >= 2:  # the first two include compilation
            times.append(time.perf_counter() - t)
    return statistics.median(times)


NEAT_PYTHON_CONFIG = """
[NEAT]
fitness_criterion = max
fitness_threshold = 100.0
pop_size = {pop}
reset_on_extinction = False
no_fitness_termination = True
seed = 0

[DefaultGenome]
activation_default = sigmoid
activation_mutate_rate = 0.0
activation_options = sigmoid
aggregation_default = sum
aggregation_mutate_rate = 0.0
aggregation_options = sum
bias_init_mean = 0.0
bias_init_stdev = 1.0
bias_max_value = 30.0
bias_min_value = -30.0
bias_mutate_power = 0.5
bias_mutate_rate = 0.7
bias_replace_rate = 0.1
compatibility_disjoint_coefficient = 1.0
compatibility_weight_coefficient = 0.5
conn_add_prob = 0.5
conn_delete_prob = 0.5
enabled_default = True
enabled_mutate_rate = 0.01
feed_forward = True
initial_connection = full
node_add_prob = 0.2
node_delete_prob = 0.2
num_hidden = 0
num_inputs = 2
num_outputs = 1
response_init_mean = 1.0
response_init_stdev = 0.0
response_max_value = 30.0
response_min_value = -30.0
response_mutate_power = 0.0
response_mutate_rate = 0.0
response_replace_rate = 0.0
weight_init_mean = 0.0
weight_init_stdev = 1.0
weight_max_value = 30
weight_min_value = -30
weight_mutate_power = 0.5
weight_mutate_rate = 0.8
weight_replace_rate = 0.1

[DefaultSpeciesSet]
compatibility_threshold = 3.0

[DefaultStagnation]
species_fitness_func = max
max_stagnation = 20
species_elitism = 2

[DefaultReproduction]
elitism = 2
survival_threshold = 0.2
"""


def neat_python_xor_generation(pop_size: int, generations: int) -> float | None:
    """Mean wall time of one neat-python XOR generation (its example config)."""
    try:
        import neat
    except ImportError:
        return None

    patterns = list(zip(XOR_INPUTS.tolist(), XOR_TARGETS.tolist(), strict=True))

    def eval_genomes(genomes, config):
        """neat-python's XOR example fitness."""
        for _, g in genomes:
            net = neat.nn.FeedForwardNetwork.create(g, config)
            err = [(net.activate(x)[0] - y) ** 2 for x, y in patterns]
            g.fitness = 4.0 - sum(err)

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "xor.ini")
        with open(path, "w") as f:
            f.write(NEAT_PYTHON_CONFIG.format(pop=pop_size))
        config = neat.Config(
            neat.DefaultGenome, neat.DefaultReproduction, neat.DefaultSpeciesSet,
            neat.DefaultStagnation, path,
        )  # fmt: skip
        population = neat.Population(config)
        t = time.perf_counter()
        population.run(eval_genomes, generations)
        return (time.perf_counter() - t) / generations


def bench_xor(generations: int) -> None:
    """Whole XOR generation, ours beside neat-python."""
    print("\n[XOR generation] evaluation + speciation + reproduction, per generation")
    for n in (150, 1000):
        ours = ours_xor_generation(n, generations)
        theirs = neat_python_xor_generation(n, generations)
        peer = "neat-python not importable"
        if theirs is not None:
            peer = f"neat-python 2.0 {theirs * 1e3:8.2f} ms  ({theirs / ours:5.1f}x)"
        print(f"  P={n:5d}: neatq_jax {ours * 1e3:8.2f} ms   {peer}")


def main() -> None:
    """Run all benchmarks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no 10k")
    args = parser.parse_args()
    repeats = 3 if args.quick else 9
    print_machine()
    print(
        f"python {platform.python_version()}, {platform.system()} "
        f"{platform.release()}, load average "
        + ", ".join(f"{x:.1f}" for x in os.getloadavg())
    )
    bench_forward(repeats)
    bench_tell([500, 1000] if args.quick else [500, 1000, 10_000], repeats)
    bench_xor(10 if args.quick else 30)


if __name__ == "__main__":
    main()

"""NEAT on your own fitness function with the neatq_jax.genome ask/tell API.

Evolves networks whose output approximates a circle test: 1 inside the unit
circle, 0 outside, on 64 fixed points. Run it:  python examples/ask_tell.py
"""

import sys

import jax
import jax.numpy as jnp

from neatq_jax import genome as G

POINTS = jax.random.uniform(jax.random.key(1), (64, 2), minval=-1.5, maxval=1.5)
INSIDE = (jnp.sum(POINTS**2, -1) < 1.0).astype(jnp.float32)
PARAMS = G.NeatParams(n_inputs=2, n_outputs=1, pop_size=150, n_max=16, c_max=48)


@jax.jit
def fitness(pop: G.Population) -> jax.Array:
    """[P] fitness ≥ 0: 64 minus the summed absolute error over the points."""
    def one(genome):
        out = jax.vmap(lambda x: G.forward(genome, x, PARAMS)[0])(POINTS)
        return 64.0 - jnp.sum(jnp.abs(out - INSIDE))
    return jax.vmap(one)(pop)


def main(generations: int = 50) -> float:
    """Evolve; print the best fitness every 10 generations; return the last."""
    state = G.init(jax.random.key(0), PARAMS)
    for gen in range(1, generations + 1):
        pop = G.ask(state)
        state, metrics = G.tell(state, fitness(pop), None, PARAMS)
        if gen % 10 == 0 or gen == generations:
            print(f"generation {gen}: best {float(metrics['best_fitness']):.2f} / 64, "
                  f"{int(metrics['species'])} species")
    return float(metrics["best_fitness"])


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 50)

"""Walker RK4 throughput: closed-form reduced 3 × 3 model vs the 12 × 12 Haug DAE.

float32, jit, vmapped over a batch of walkers; prints steps/s (walker-steps per
second) for both forms and their ratio.

    python benchmarks/walker_physics.py [--batch 500] [--steps 200] [--repeats 5]
"""

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax.physics import walker as w


def make_runner(deriv_fn, params, n_steps):
    """jit(scan of n_steps vmapped RK4 steps) over states [B, 8], activations [B, 2]."""
    step = jax.vmap(lambda s, u: w.rk4_step(s, u, params, deriv_fn=deriv_fn))

    @jax.jit
    def run(states, acts):
        def body(s, _):
            return step(s, acts), None

        return jax.lax.scan(body, states, None, length=n_steps)[0]

    return run


def time_runner(run, states, acts, repeats):
    """Best wall time of ``repeats`` calls after one compile/warm-up call."""
    t0 = time.perf_counter()
    run(states, acts).block_until_ready()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(states, acts).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return best, compile_s


def cpu_model() -> str:
    """CPU model name; platform.processor() is often empty on Linux."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    print(f"platform: {platform.platform()}  cpu: {cpu_model()}")
    print(f"cpu count: {os.cpu_count()}  python: {platform.python_version()}")
    print(
        f"jax {jax.__version__}  backend: {jax.default_backend()}  "
        f"devices: {jax.devices()}"
    )
    print(
        f"float32, jit, vmap batch {args.batch}, {args.steps} RK4 steps per call, "
        f"best of {args.repeats}"
    )

    rng = np.random.default_rng(0)
    # Near upright with small random tilts/velocities and random actions.
    states = np.tile(np.asarray(w.initial_state(jnp.float32)), (args.batch, 1))
    states[:, :6] += rng.normal(0, 0.02, (args.batch, 6)).astype(np.float32)
    states = jnp.asarray(states, jnp.float32)
    acts = jnp.asarray(w.ACTIONS, jnp.float32)[rng.integers(0, 6, args.batch)]
    params = w.WalkerParams()

    results = {}
    for name, fn in [("reduced", w.derivative), ("dae", w.dae_derivative)]:
        run = make_runner(fn, params, args.steps)
        best, compile_s = time_runner(run, states, acts, args.repeats)
        rate = args.batch * args.steps / best
        results[name] = rate
        print(
            f"{name:>8}: {rate:14,.0f} walker-steps/s  "
            f"({best * 1e3:8.2f} ms/call, compile+first {compile_s:.2f} s)"
        )
    print(f"   ratio: reduced / dae = {results['reduced'] / results['dae']:.1f}x")


if __name__ == "__main__":
    main()

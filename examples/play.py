"""Play a run's saved network in your own loop: frozen, greedy, from a fresh start.

    python examples/play.py RUN_DIR [--seed K]

``load_controller`` gives the run's task, its params and the network's greedy
``act``; the loop below is all a controller needs. (A walker played one step at
a time may fall sooner than in the run's batched test: docs/results.md; the run's
``summary.json`` → ``alone`` and ``neatq evaluate RUN_DIR`` say whether it walks
played alone, as here.)
"""

from __future__ import annotations

import argparse
import sys

import jax

from neatq_jax.config import ConfigError
from neatq_jax.controller import load_controller


def play(run_dir: str, seed: int = 0) -> dict:
    """One frozen greedy episode of ``run_dir``'s saved network: its return,
    length and whether the task's success test was met on the way."""
    ctrl = load_controller(run_dir)
    step = jax.jit(lambda key, s, a: ctrl.task.step(key, s, a, ctrl.params))
    key, start = jax.random.split(jax.random.key(seed))
    obs, state = ctrl.task.reset(start, ctrl.params)
    ret, steps, success, done = 0.0, 0, False, False
    while not done:
        key, now = jax.random.split(key)
        obs, state, reward, term, trunc, info = step(now, state, ctrl.act(obs))
        ret, steps = ret + float(reward), steps + 1
        success = success or bool(info.get("success", False))
        done = bool(term | trunc)
    if "success" not in info:  # the task's test is the return
        success = ret >= ctrl.target_return
    return {"network": ctrl.network.get("kind"), "return": ret, "steps": steps,
            "success": success}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        print(play(args.run_dir, args.seed))
    except ConfigError as err:
        print(f"play.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Experiment ``pendulum_neatq``: NEAT+Q swing-up and balance (thesis ch. 4, SPEC §5).

Inputs are the wrapped angle and the clipped velocity scaled to [−1, 1]; the
three outputs are the Q-values of +20, 0 and −20 N m; the reward is
(1 − cos θ)·Δt and every episode starts at rest hanging down. The run stops at
the first episode that balances 10 s in a row within ±30° of upright; that
network's greedy rollout from rest is then evaluated like the tabular learner's
(zero-torque fraction, 5 % settling time, oscillation centre) and written to
``trajectory.csv``.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import checkpoint_section, top_fields
from neatq_jax.experiments.neatq_common import neatq_section, quirks_section, train_neatq
from neatq_jax.experiments.pendulum_qtable import pendulum_section
from neatq_jax.experiments.pendulum_qtable import validate as validate_pendulum
from neatq_jax.experiments.xor import neat_params, neat_section
from neatq_jax.physics import pendulum as phys
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import pendulum as task

THESIS = {
    "generation_solved": 1,
    "hidden_nodes": 0,
    "zero_torque_fraction": 0.379,
    "settling_time_s": 7.27,
    "oscillation_centre_rad": 3.1416,
    "matlab_time_s": 2400.0,
}
N_INPUTS, N_OUTPUTS = 2, task.NUM_ACTIONS
DEFAULTS = G.NeatParams(n_inputs=N_INPUTS, n_outputs=N_OUTPUTS, pop_size=1000,
                        n_max=12, c_max=40)

SCHEMA = {
    C.TOP: top_fields("pendulum_neatq"),
    "pendulum": pendulum_section(),
    "neat": neat_section(DEFAULTS),
    "neatq": neatq_section(episodes_per_individual=100, lanes=250),
    "quirks": quirks_section(),
    "checkpoint": checkpoint_section(),
}


def validate(cfg: C.Config) -> None:
    """Cross-field checks of the pendulum and the NEAT sizes."""
    validate_pendulum(cfg)
    neat_params(cfg["neat"], N_INPUTS, N_OUTPUTS)


def make_task(cfg: C.Config) -> NQ.Task:
    """The NEAT+Q variant of the pendulum task."""
    env = task.make_params(phys.PendulumParams(**cfg["pendulum"]), variant="neatq")
    return NQ.Task(task.reset, task.step_env, env, task.NUM_ACTIONS)


def evaluate_genome(genome: G.Genome, tk: NQ.Task, neat: G.NeatParams
                    ) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
    """Greedy rollout from rest; thesis metrics plus the trajectory arrays."""
    rollout = jax.jit(NQ.greedy_rollout, static_argnums=(2, 3, 4))
    states, _, rewards, infos, _ = jax.device_get(
        rollout(G.dense_weights(genome), genome, tk, neat, tk.params.max_steps)
    )
    metrics = task.rollout_metrics(states.theta, infos["torque"], tk.params.dt,
                                   tk.params.goal_seconds)
    metrics["greedy_return"] = float(np.sum(rewards))
    return metrics, states.theta, states.theta_dot, infos["torque"]


def train(cfg: C.Config, run: RunDir, progress: Progress) -> dict[str, Any]:
    """Run NEAT+Q on the pendulum; write the run directory; return the summary."""
    tk = make_task(cfg)
    neat = neat_params(cfg["neat"], N_INPUTS, N_OUTPUTS)

    def evaluate(genome: G.Genome, run: RunDir) -> dict[str, Any]:
        metrics, theta, theta_dot, torque = evaluate_genome(genome, tk, neat)
        t = tk.params.dt * np.arange(1, theta.size + 1)
        run.write_csv("trajectory.csv", ("t", "theta", "theta_dot", "torque"),
                      zip(t.round(6), theta, theta_dot, torque, strict=True))
        return metrics

    return train_neatq(cfg, run, progress, tk, neat, evaluate, THESIS)

"""Experiment ``pendulum_neatq``: NEAT+Q swing-up and balance (thesis ch. 4, SPEC §5).

Inputs are the wrapped angle and the clipped velocity scaled to [−1, 1]; the
three outputs are the Q-values of +20, 0 and −20 N m; the reward is
(1 − cos θ)·Δt and every episode starts at rest hanging down. Success is 10 s in
a row within ±30° of upright. The solution's frozen greedy rollout from rest is
scored like the tabular learner's (zero-torque fraction, 5 % settling time,
oscillation centre) and written to ``trajectory.csv``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax.experiments import sections
from neatq_jax.experiments.neatq_program import NeatQExperiment, Scoring, TaskSetup
from neatq_jax.experiments.pendulum_qtable import pendulum_section, validate_pendulum
from neatq_jax.neatq.observe import ObsScaling
from neatq_jax.physics import pendulum as phys
from neatq_jax.tasks import pendulum as task

THESIS = {
    "generation_solved": 1,
    "hidden_nodes": 0,
    "zero_torque_fraction": 0.379,
    "settling_time_s": 7.27,
    "oscillation_centre_rad": 3.1416,
    "matlab_time_s": 2400.0,
}
DEFAULTS = G.NeatParams(n_inputs=2, n_outputs=task.NUM_ACTIONS, pop_size=1000,
                        n_max=12, c_max=40)
# Perturbed starts of `neatq evaluate --perturb` (issue 13): ±0.1 rad, ±0.1 rad/s.
PERTURBATION = (0.1, 0.1)

SCHEMA = {
    C.TOP: sections.top_fields("pendulum_neatq"),
    "pendulum": pendulum_section(),
    "neat": sections.neat_section(DEFAULTS),
    "neatq": sections.neatq_section(episodes_per_individual=100, lanes=250),
    "quirks": sections.quirks_section(),
    "checkpoint": sections.checkpoint_section(),
}


def scoring(params: task.EnvParams) -> Scoring:
    """Thesis metrics of a pendulum trace (θ, θ̇, torque per step)."""

    def score(rows: np.ndarray) -> dict[str, Any]:
        return task.rollout_metrics(rows[:, 0], rows[:, 2], params.dt,
                                    params.goal_seconds)

    return Scoring(task.TRACE_FIELDS, params.dt, score)


def make_setup(cfg: C.Config) -> TaskSetup:
    """The NEAT+Q variant of the pendulum task."""
    validate_pendulum(cfg)
    physics = phys.PendulumParams(**cfg["pendulum"])
    params = task.make_params(physics, variant="neatq")
    perturbed = task.make_params(physics, variant="neatq", start_noise=PERTURBATION)
    return TaskSetup(task.PendulumTask(params), params, ObsScaling(), scoring(params),
                     params, perturbed, THESIS)


EXPERIMENT = NeatQExperiment("pendulum_neatq", SCHEMA, make_setup)

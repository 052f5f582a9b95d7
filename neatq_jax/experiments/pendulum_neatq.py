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

import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import (
    checkpoint_section,
    neat_params,
    neat_section,
    neatq_common,
    top_fields,
)
from neatq_jax.experiments.neatq_common import (
    Scoring,
    neatq_section,
    quirks_section,
)
from neatq_jax.experiments.pendulum_qtable import pendulum_section
from neatq_jax.experiments.pendulum_qtable import validate as validate_pendulum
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
N_INPUTS, N_OUTPUTS = 2, task.NUM_ACTIONS
DEFAULTS = G.NeatParams(
    n_inputs=N_INPUTS, n_outputs=N_OUTPUTS, pop_size=1000, n_max=12, c_max=40
)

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
    neatq_common.validate_groups(cfg)


def make_task(cfg: C.Config) -> NQ.Task:
    """The NEAT+Q variant of the pendulum task."""
    env = task.make_params(phys.PendulumParams(**cfg["pendulum"]), variant="neatq")
    return NQ.Task(task.reset, task.step_env, env, task.NUM_ACTIONS, task.trace)


def scoring(tk: NQ.Task) -> Scoring:
    """Thesis metrics of a pendulum trace (θ, θ̇, torque per step)."""

    def score(rows: np.ndarray) -> dict[str, Any]:
        return task.rollout_metrics(rows[:, 0], rows[:, 2], tk.params.dt,
                                    tk.params.goal_seconds)

    return Scoring(task.TRACE_FIELDS, tk.params.dt, score)


RESUMABLE = True  # train() takes resume=/force= (``neatq train --resume``)
WALL_TIME_FIELDS = neatq_common.WALL_TIME_FIELDS  # named in summary.json
EXPERIMENT = neatq_common.Experiment(make_task, N_INPUTS, N_OUTPUTS, scoring, THESIS)
train = EXPERIMENT.train
evaluate = EXPERIMENT.evaluate
neat_of = EXPERIMENT.neat_of

"""Experiment ``walker_neatq``: NEAT+Q learns to walk for 30 s (thesis ch. 5, SPEC §6).

Inputs are the 8 walker state variables clipped and scaled to [−1, 1]; the six
outputs are the Q-values of the torso/swing activations of Table 5.1; the reward
is (cos θ1 − cos θ1_prev)·sin θ3. The run stops at the first episode that lasts
30 s. That network's deterministic greedy 30 s rollout is evaluated for the
thesis' gait metrics and written to ``trajectory.csv`` (t, the 8 state variables,
the activations, heel strikes); ``neatq evaluate RUN_DIR`` re-runs it.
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
from neatq_jax.physics import walker as phys
from neatq_jax.tasks import walker as task

THESIS = {
    "generation_solved": 23,
    "matlab_time_s": 12 * 3600 + 20 * 60,
    **task.THESIS_GAIT,
    "hidden_nodes": 1,
    "enabled_connections": 59,
}
N_INPUTS, N_OUTPUTS = 8, task.NUM_ACTIONS
DEFAULTS = G.NeatParams(
    n_inputs=N_INPUTS, n_outputs=N_OUTPUTS, pop_size=500, n_max=24, c_max=96
)
_P = phys.WalkerParams()

SCHEMA = {
    C.TOP: top_fields("walker_neatq"),
    "walker": {
        "slope": C.real(
            _P.slope, "ground slope β [rad], > 0 downhill", lo=-0.5, hi=0.5
        ),
        "torque_model": C.choice(
            _P.torque_model,
            phys.TORQUE_MODELS,
            "body: listing; joint: with reaction torques",
        ),
        "tau": C.positive(_P.tau, "torque filter time constant [s]"),
        "T3max": C.positive(_P.T3max, "torso torque at full activation [N m]"),
        "T2max": C.positive(_P.T2max, "swing torque at full activation [N m]"),
        "dt": C.positive(_P.dt, "RK4 step [s]"),
        "episode_seconds": C.positive(30.0, "episode length = success [s]"),
        "quirk_first_reward_dt": C.boolean(False, "listing: d_last = cos θ1·dt"),
    },
    "neat": neat_section(DEFAULTS),
    "neatq": neatq_section(episodes_per_individual=20, lanes=0),
    "quirks": quirks_section(),
    "checkpoint": checkpoint_section(),
}


def validate(cfg: C.Config) -> None:
    """Cross-field checks: NEAT sizes and an episode of at least one step."""
    neat_params(cfg["neat"], N_INPUTS, N_OUTPUTS)
    neatq_common.validate_groups(cfg)
    w = cfg["walker"]
    if w["episode_seconds"] < w["dt"]:
        raise C.ConfigError("walker.episode_seconds: must be at least walker.dt")


def make_task(cfg: C.Config) -> NQ.Task:
    """The walker task from the ``[walker]`` section."""
    w = dict(cfg["walker"])
    seconds, quirk = w.pop("episode_seconds"), w.pop("quirk_first_reward_dt")
    env = task.make_params(
        phys.WalkerParams(**w), episode_seconds=seconds, quirk_first_reward_dt=quirk
    )
    return NQ.Task(task.reset, task.step_env, env, task.NUM_ACTIONS, task.trace)


def scoring(tk: NQ.Task) -> Scoring:
    """Thesis gait metrics of a walker trace (see ``tasks.walker.trace``)."""
    col = {name: i for i, name in enumerate(task.TRACE_FIELDS)}

    def score(rows: np.ndarray) -> dict[str, Any]:
        return task.gait_metrics(rows[:, col["strike"]] > 0.5, rows[:, col["stance_x"]],
                                 rows[:, col["hip_x"]], tk.params)

    return Scoring(task.TRACE_FIELDS, tk.params.physics.dt, score)


RESUMABLE = True  # train() takes resume=/force= (``neatq train --resume``)
WALL_TIME_FIELDS = neatq_common.WALL_TIME_FIELDS  # named in summary.json
EXPERIMENT = neatq_common.Experiment(make_task, N_INPUTS, N_OUTPUTS, scoring, THESIS)
train = EXPERIMENT.train
evaluate = EXPERIMENT.evaluate
neat_of = EXPERIMENT.neat_of

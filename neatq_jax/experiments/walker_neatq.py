"""Experiment ``walker_neatq``: NEAT+Q learns to walk for 30 s (thesis ch. 5, SPEC §6).

Inputs are the 8 walker state variables clipped and scaled to [−1, 1]; the six
outputs are the Q-values of the torso/swing activations of Table 5.1; the reward
is (cos θ1 − cos θ1_prev)·sin θ3. Success is an episode that lasts 30 s. The
solution's frozen greedy 30 s rollout is scored for the thesis' gait metrics and
written to ``trajectory.csv``; ``neatq evaluate RUN_DIR`` re-runs it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax.experiments import sections
from neatq_jax.experiments.neatq_program import NeatQExperiment, Scoring, TaskSetup
from neatq_jax.neatq.observe import ObsScaling
from neatq_jax.physics import walker as phys
from neatq_jax.tasks import walker as task

THESIS = {
    "generation_solved": 23,
    "matlab_time_s": 12 * 3600 + 20 * 60,
    **task.THESIS_GAIT,
    "hidden_nodes": 1,
    "enabled_connections": 59,
}
DEFAULTS = G.NeatParams(n_inputs=8, n_outputs=task.NUM_ACTIONS, pop_size=500,
                        n_max=24, c_max=96)
# Perturbed starts of `neatq evaluate --perturb` (issue 13): angles ±0.05 rad,
# angular velocities ±0.1 rad/s.
PERTURBATION = (0.05, 0.1)
MAX_STEPS = 10_000_000  # an episode longer than this is a typo, not a plan
_P = phys.WalkerParams()

SCHEMA = {
    C.TOP: sections.top_fields("walker_neatq"),
    "walker": {
        "slope": C.real(_P.slope, "ground slope β [rad], > 0 downhill",
                        lo=-0.5, hi=0.5),
        "torque_model": C.choice(_P.torque_model, phys.TORQUE_MODELS,
                                 "body: listing; joint: with reaction torques"),
        "tau": C.positive(_P.tau, "torque filter time constant [s]"),
        "T3max": C.positive(_P.T3max, "torso torque at full activation [N m]"),
        "T2max": C.positive(_P.T2max, "swing torque at full activation [N m]"),
        "dt": C.positive(_P.dt, "RK4 step [s]"),
        "episode_seconds": C.positive(30.0, "episode length = success [s]"),
        "quirk_first_reward_dt": C.boolean(False, "listing: d_last = cos θ1·dt"),
        "start_angle_noise": C.real(
            0.0, "training starts: uniform ± this on θ1, θ2, θ3 [rad]", lo=0.0,
            hi=0.5),
        "start_rate_noise": C.real(
            0.0, "training starts: uniform ± this on the angular rates [rad/s]",
            lo=0.0, hi=5.0),
    },
    "neat": sections.neat_section(DEFAULTS),
    "neatq": sections.neatq_section(episodes_per_individual=20, lanes=0),
    "quirks": sections.quirks_section(),
    "checkpoint": sections.checkpoint_section(),
}


def env_params(cfg: C.Config, noise: tuple[float, float] | None = None
               ) -> task.EnvParams:
    """The walker task's params from ``[walker]`` (``noise`` overrides its start
    perturbation)."""
    w = dict(cfg["walker"])
    seconds, quirk = w.pop("episode_seconds"), w.pop("quirk_first_reward_dt")
    own = (w.pop("start_angle_noise"), w.pop("start_rate_noise"))
    steps = seconds / w["dt"]
    if not steps < MAX_STEPS:
        raise C.ConfigError(
            f"walker.episode_seconds: {seconds} s at dt = {w['dt']} s is "
            f"{steps:.3g} steps; at most {MAX_STEPS:,} (raise dt or shorten it)")
    if steps < 0.5:
        raise C.ConfigError("walker.episode_seconds: must be at least walker.dt")
    return task.make_params(phys.WalkerParams(**w), episode_seconds=seconds,
                            quirk_first_reward_dt=quirk,
                            start_noise=own if noise is None else noise)


def scoring(params: task.EnvParams) -> Scoring:
    """Thesis gait metrics of a walker trace (see ``tasks.walker.trace``)."""
    col = {name: i for i, name in enumerate(task.TRACE_FIELDS)}

    def score(rows: np.ndarray) -> dict[str, Any]:
        return task.gait_metrics(rows[:, col["strike"]] > 0.5, rows[:, col["stance_x"]],
                                 rows[:, col["hip_x"]], params)

    return Scoring(task.TRACE_FIELDS, params.physics.dt, score)


def make_setup(cfg: C.Config) -> TaskSetup:
    """The walker task of a resolved config."""
    params = env_params(cfg)
    return TaskSetup(task.WalkerTask(params), params, ObsScaling(), scoring(params),
                     env_params(cfg, (0.0, 0.0)), env_params(cfg, PERTURBATION),
                     THESIS)


EXPERIMENT = NeatQExperiment("walker_neatq", SCHEMA, make_setup)

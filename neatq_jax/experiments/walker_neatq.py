"""Experiment ``walker_neatq``: NEAT+Q learns to walk for 30 s (thesis ch. 5, SPEC §6).

Inputs are the 8 walker state variables clipped and scaled to [−1, 1]; the six
outputs are the Q-values of the torso/swing activations of Table 5.1; the reward
is (cos θ1 − cos θ1_prev)·sin θ3. The run stops at the first episode that lasts
30 s. That network's deterministic greedy 30 s rollout is evaluated for the
thesis' gait metrics and written to ``trajectory.csv`` (t, the 8 state variables,
the activations, heel strikes); ``neatq evaluate RUN_DIR`` re-runs it.
"""

from __future__ import annotations

import json
from typing import Any

import jax
import numpy as np

from neatq_jax import config as C
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import checkpoint_section, top_fields
from neatq_jax.experiments.neatq_common import neatq_section, quirks_section, train_neatq
from neatq_jax.experiments.xor import genome_from_json, neat_params, neat_section
from neatq_jax.physics import walker as phys
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import walker as task

THESIS = {
    "generation_solved": 23,
    "matlab_time_s": 12 * 3600 + 20 * 60,
    **task.THESIS_GAIT,
    "hidden_nodes": 1,
    "enabled_connections": 59,
}
N_INPUTS, N_OUTPUTS = 8, task.NUM_ACTIONS
DEFAULTS = G.NeatParams(n_inputs=N_INPUTS, n_outputs=N_OUTPUTS, pop_size=500,
                        n_max=24, c_max=96)
_P = phys.WalkerParams()

SCHEMA = {
    C.TOP: top_fields("walker_neatq"),
    "walker": {
        "slope": C.real(_P.slope, "ground slope β [rad], > 0 downhill", lo=-0.5, hi=0.5),
        "torque_model": C.choice(_P.torque_model, phys.TORQUE_MODELS,
                                 "body: listing; joint: with reaction torques"),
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
    w = cfg["walker"]
    if w["episode_seconds"] < w["dt"]:
        raise C.ConfigError("walker.episode_seconds: must be at least walker.dt")


def make_task(cfg: C.Config) -> NQ.Task:
    """The walker task from the ``[walker]`` section."""
    w = dict(cfg["walker"])
    seconds, quirk = w.pop("episode_seconds"), w.pop("quirk_first_reward_dt")
    env = task.make_params(phys.WalkerParams(**w), episode_seconds=seconds,
                           quirk_first_reward_dt=quirk)
    return NQ.Task(task.reset, task.step_env, env, task.NUM_ACTIONS)


def evaluate_genome(genome: G.Genome, tk: NQ.Task, neat: G.NeatParams
                    ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Deterministic greedy rollout; gait metrics and per-step trajectory arrays."""
    rollout = jax.jit(NQ.greedy_rollout, static_argnums=(2, 3, 4))
    states, _, _, infos, done = jax.device_get(
        rollout(G.dense_weights(genome), genome, tk, neat, tk.params.max_steps)
    )
    live = ~np.asarray(done)  # steps taken before the episode ended
    metrics = task.gait_metrics(infos["strike"][live], infos["stance_x"][live],
                                infos["hip_x"][live], tk.params)
    metrics["hidden_nodes"] = int(G.num_hidden(genome))
    metrics["enabled_connections"] = int(G.num_enabled(genome))
    traj = {"state": states.physics[live], "activation": infos["activation"][live],
            "strike": infos["strike"][live]}
    return metrics, traj


def _write_trajectory(run: RunDir, traj: dict[str, np.ndarray], dt: float) -> None:
    t = dt * np.arange(1, traj["strike"].size + 1)
    header = ("t", "theta1", "theta2", "theta3", "dtheta1", "dtheta2", "dtheta3",
              "T3", "T2", "u_torso", "u_swing", "strike")
    rows = (
        (f"{t[i]:.3f}", *(f"{v:.6f}" for v in traj["state"][i]),
         *(f"{v:g}" for v in traj["activation"][i]), int(traj["strike"][i]))
        for i in range(t.size)
    )
    run.write_csv("trajectory.csv", header, rows)


def train(cfg: C.Config, run: RunDir, progress: Progress) -> dict[str, Any]:
    """Run NEAT+Q on the walker; write the run directory; return the summary."""
    tk = make_task(cfg)
    neat = neat_params(cfg["neat"], N_INPUTS, N_OUTPUTS)

    def evaluate(genome: G.Genome, run: RunDir) -> dict[str, Any]:
        metrics, traj = evaluate_genome(genome, tk, neat)
        _write_trajectory(run, traj, tk.params.physics.dt)
        return metrics

    return train_neatq(cfg, run, progress, tk, neat, evaluate, THESIS)


def evaluate(run: RunDir) -> dict[str, Any]:
    """Re-run the greedy rollout of a run's saved ``solution.json``."""
    from neatq_jax.experiments import load

    cfg, _ = load(run.file("config.toml"))
    try:
        data = json.loads(run.file("solution.json").read_text())
    except OSError:
        raise C.ConfigError(f"{run.path}: no solution.json (the run did not solve)"
                            ) from None
    neat = neat_params(cfg["neat"], N_INPUTS, N_OUTPUTS)
    tk = make_task(cfg)
    metrics, traj = evaluate_genome(genome_from_json(data, neat), tk, neat)
    _write_trajectory(run, traj, tk.params.physics.dt)
    return {"task": "walker_neatq", "greedy": metrics}

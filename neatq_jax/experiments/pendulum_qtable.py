"""Experiment ``pendulum_qtable``: tabular Q-learning swing-up (thesis ch. 3, SPEC §2).

Trains ``num_learners`` independent tables for ``episodes`` episodes each, in
compiled chunks of ``chunk_episodes`` (one progress line and one ``metrics.jsonl``
line per chunk), then runs each learner's greedy rollout from rest and reports the
thesis metrics. Artefacts: ``qtable.npy`` ``[R, 60, 61, 3]`` (axis order angle bin,
velocity bin, action) and ``trajectory.csv`` (learner, t, θ, θ̇, torque).

The trainer state (tables, key data, episode and env-step counters) is
checkpointed after every ``checkpoint.every`` chunks; ``neatq train --resume``
continues from the latest one and ends bit-identical to an uninterrupted run
except :data:`WALL_TIME_FIELDS`.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import config as C
from neatq_jax import qtable as Q
from neatq_jax.checkpoint import Checkpointer, GracefulStop, Interrupted, Session
from neatq_jax.devices import call_placed
from neatq_jax.experiments import checkpoint_section, top_fields
from neatq_jax.physics import pendulum as phys
from neatq_jax.progress import Progress
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import pendulum as task

THESIS = {
    "zero_torque_fraction": 0.430,
    "settling_time_s": 7.14,
    "oscillation_centre_rad": -3.07,
    "cpp_time_s": 300.0,
}


def pendulum_section() -> dict[str, C.Field]:
    """The ``[pendulum]`` physics section (thesis-text defaults)."""
    d = phys.PendulumParams()
    return {
        "mass": C.positive(d.mass, "rod mass m [kg]"),
        "length": C.positive(d.length, "rod length L [m]"),
        "com_fraction": C.real(
            d.com_fraction, "COM at d·L from the pivot", lo=0.0, hi=1.0, lo_open=True
        ),
        "gravity": C.positive(d.gravity, "g [m/s²]"),
        "max_torque": C.positive(d.max_torque, "torque of the ± actions [N m]"),
    }


SCHEMA = {
    C.TOP: top_fields("pendulum_qtable"),
    "pendulum": pendulum_section(),
    "qlearning": {
        "episodes": C.integer(1_000_000, "training episodes E per learner", lo=1),
        "alpha0": C.probability(0.9, "initial learning rate, annealed linearly to 0"),
        "gamma": C.probability(0.9, "discount factor"),
        "epsilon": C.probability(0.3, "exploration probability"),
        "num_learners": C.integer(1, "independent learners R run together", lo=1),
        "chunk_episodes": C.integer(
            20_000, "episodes per compiled call (progress granularity)", lo=1
        ),
    },
    "quirks": {
        "no_terminal_update": C.boolean(
            False, "listing: break before updating on the terminal step"
        ),
        "ties_to_last_action": C.boolean(
            False, "listing: MaxValue sends ties to action 3 (−Tmax)"
        ),
    },
    "checkpoint": checkpoint_section(),
}


def validate(cfg: C.Config) -> None:
    """Cross-field checks: the torque must be below m g L d (so it must swing up)."""
    p = cfg["pendulum"]
    hold = p["mass"] * p["gravity"] * p["length"] * p["com_fraction"]
    if p["max_torque"] >= hold:
        raise C.ConfigError(
            f"pendulum.max_torque: must be below m·g·L·d = {hold:.4g} N m so the "
            f"pendulum has to swing up, got {p['max_torque']}"
        )


def env_params(cfg: C.Config) -> task.EnvParams:
    """Task params of the tabular variant from the ``[pendulum]`` section."""
    return task.make_params(phys.PendulumParams(**cfg["pendulum"]), variant="tabular")


def q_params(cfg: C.Config) -> Q.QParams:
    """Learning constants and quirks from the config."""
    q = cfg["qlearning"]
    return Q.QParams(
        alpha0=q["alpha0"],
        gamma=q["gamma"],
        epsilon=q["epsilon"],
        episodes=q["episodes"],
        **cfg["quirks"],
    )


# Module-level jits with the (hashable) params static: repeated runs in one
# process (tests, notebooks, resumes) reuse the compiled programs.
_train_chunk = jax.jit(Q.train_chunk, static_argnums=(2, 3, 4, 5))


@functools.partial(jax.jit, static_argnums=(2, 3))
def _greedy_rollouts(
    tables: jax.Array, keys: jax.Array, env: task.EnvParams, qp: Q.QParams
) -> Q.Rollout:
    """Greedy rollouts of all learners ``tables`` [R, TABLE_SIZE]; each [R, T]."""

    def one(table, key_data):
        key = jax.random.fold_in(jax.random.wrap_key_data(key_data), 0)
        return Q.greedy_rollout(table, key, env, qp)

    return jax.vmap(one)(tables, keys)


def evaluate_tables(
    tables: np.ndarray, keys: np.ndarray, env: task.EnvParams, qp: Q.QParams
) -> tuple[list[dict[str, Any]], Q.Rollout]:
    """Greedy rollout of each learner in ``tables`` [R, TABLE_SIZE]; metrics each."""
    rollouts = _greedy_rollouts(jnp.asarray(tables), jnp.asarray(keys), env, qp)
    rollouts = jax.tree.map(np.asarray, rollouts)
    metrics = []
    for r in range(tables.shape[0]):
        m = task.rollout_metrics(
            rollouts.theta[r], rollouts.torque[r], env.dt, env.goal_seconds
        )
        m["greedy_return"] = float(rollouts.reward[r].sum())
        metrics.append(m)
    return metrics, rollouts


def _aggregate(per_learner: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "learners": len(per_learner),
        "success_count": sum(m["success"] for m in per_learner),
    }
    for key in (
        "zero_torque_fraction",
        "settling_time_s",
        "first_reach_5pct_s",
        "oscillation_centre_rad",
        "greedy_return",
    ):
        vals = [m[key] for m in per_learner if m[key] is not None]
        out[f"{key}_mean"] = float(np.mean(vals)) if vals else None
        out[f"{key}_std"] = float(np.std(vals)) if vals else None
    return out


def _write_trajectory(run: RunDir, rollouts: Q.Rollout, dt: float) -> None:
    t = dt * np.arange(1, rollouts.theta.shape[1] + 1)
    rows = (
        (
            r,
            f"{t[i]:.6f}",
            f"{rollouts.theta[r, i]:.6f}",
            f"{rollouts.theta_dot[r, i]:.6f}",
            f"{rollouts.torque[r, i]:g}",
        )
        for r in range(rollouts.theta.shape[0])
        for i in range(t.size)
    )
    run.write_csv(
        "trajectory.csv", ("learner", "t", "theta", "theta_dot", "torque"), rows
    )


RESUMABLE = True  # train() takes resume=/force= (``neatq train --resume``)

# Fields of summary.json and of each metrics.jsonl line that measure time; all
# others are bit-identical between a resumed and an uninterrupted run.
WALL_TIME_FIELDS = ("wall_time_s", "compile_time_s", "env_steps_per_s")


def initial_state(cfg: C.Config) -> dict[str, Any]:
    """The trainer state before episode 1: the checkpointed pytree.

    ``tables`` [R, TABLE_SIZE] f32, ``keys`` [R, 2] uint32 (key data),
    ``episodes`` and ``env_steps`` int64 [] (numpy, so no int32 overflow).
    """
    learners = Q.init_learners(
        jax.random.key(cfg["seed"]), cfg["qlearning"]["num_learners"]
    )
    return {
        "tables": learners.tables,
        "keys": learners.keys,
        "episodes": np.zeros((), np.int64),
        "env_steps": np.zeros((), np.int64),
    }


def train(
    cfg: C.Config,
    run: RunDir,
    progress: Progress,
    *,
    resume: bool = False,
    force: bool = False,
) -> dict[str, Any]:
    """Train, evaluate and write the run directory; return the summary.

    Checkpoints go to ``run/checkpoints`` after every ``checkpoint.every``
    chunks (step = chunks done; step 0 is the initial state) and after the last.
    With ``resume`` the latest good checkpoint is restored and training goes on
    from there; chunking is deterministic in (state, first episode), so the
    result equals an uninterrupted run's except :data:`WALL_TIME_FIELDS`.
    ``force`` accepts a config that differs from the checkpoint's.
    """
    env, qp = env_params(cfg), q_params(cfg)
    q = cfg["qlearning"]
    total, num_learners = q["episodes"], q["num_learners"]
    chunk = min(q["chunk_episodes"], total)
    state = initial_state(cfg)
    compiled: dict[int, Any] = {}
    mesh = Q.learner_mesh(num_learners)  # learners split over the cores
    if mesh is not None:
        progress.message(f"neatq: {num_learners} learners over {mesh.size} devices")
    with Checkpointer(run, cfg) as ckpt, GracefulStop() as stop:
        session = Session(ckpt, stop, run)
        step, state = session.begin(
            state, resume=resume, force=force, progress=progress,
            describe=lambda _, st: f"{int(st['episodes'])}/{total} episodes",
        )  # fmt: skip
        learners = Q.Learners(state["tables"], state["keys"])
        done, env_steps = int(state["episodes"]), int(state["env_steps"])

        def snapshot() -> dict[str, Any]:
            """The trainer state now, as :func:`initial_state` lays it out."""
            return {
                "tables": learners.tables,
                "keys": learners.keys,
                "episodes": np.asarray(done, np.int64),
                "env_steps": np.asarray(env_steps, np.int64),
            }

        def stop_here() -> Interrupted:
            """Save the last complete chunk and build the stop to raise."""
            return session.interrupt(
                step, snapshot(), f"after {done}/{total} episodes (chunk {step})"
            )

        progress.start(total, "episodes")
        while done < total:
            if stop.requested:  # arrived before the first chunk
                raise stop_here()
            n = min(chunk, total - done)
            t0 = time.perf_counter()
            if n not in compiled:  # at most two shapes: the chunk and the remainder
                # Lowered from shapes: restored arrays may sit on one device only.
                shapes = jax.tree.map(
                    lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), learners
                )
                compiled[n] = _train_chunk.lower(
                    shapes, jnp.int32(done + 1), n, env, qp, mesh
                ).compile()
                session.compile_s += time.perf_counter() - t0
                t0 = time.perf_counter()
            learners, stats = call_placed(compiled[n], learners, jnp.int32(done + 1))
            stats = jax.tree.map(np.asarray, stats)  # blocks until the chunk is done
            chunk_s = time.perf_counter() - t0
            done += n
            step += 1
            steps = int(stats.length.sum())
            env_steps += steps
            record = {
                "episodes": done,
                "mean_return": float(stats.episode_return.mean()),
                "mean_length": float(stats.length.mean()),
                "terminated_fraction": float(stats.terminated.mean()),
                "env_steps": env_steps,
                "env_steps_per_s": steps / chunk_s,
                "wall_time_s": session.wall(),
            }
            run.append_metrics(record)  # before the save: it records the length
            if stop.requested:
                raise stop_here()
            session.save(step, snapshot())
            progress.update(
                done,
                f"return {record['mean_return']:8.2f}  "
                f"{record['env_steps_per_s'] / 1e6:5.2f} M steps/s",
            )
        session.save(step, snapshot(), force=True)
    train_s, compile_s = session.wall(), session.compile_time()
    progress.finish()

    tables = np.asarray(learners.tables)
    per_learner, rollouts = evaluate_tables(tables, np.asarray(learners.keys), env, qp)
    run.write_npy(
        "qtable.npy",
        tables.reshape(num_learners, Q.ANGLE_BINS, Q.VELOCITY_BINS, Q.NUM_ACTIONS),
    )
    run.write_npy("learner_keys.npy", np.asarray(learners.keys))
    _write_trajectory(run, rollouts, env.dt)
    summary = {
        "task": "pendulum_qtable",
        "episodes_per_learner": total,
        "dt_s": env.dt,
        "steps_per_episode": env.max_steps,
        **_aggregate(per_learner),
        "per_learner": per_learner,
        "env_steps": env_steps,
        "step_slots": total * env.max_steps * num_learners,
        "wall_time_s": train_s,
        "compile_time_s": compile_s,
        "env_steps_per_s": env_steps / max(train_s - compile_s, 1e-9),
        "thesis": THESIS,
        # Apply to summary.json and to every metrics.jsonl line.
        "wall_time_fields": list(WALL_TIME_FIELDS),
    }
    run.write_json("summary.json", summary)
    return summary


def evaluate(run: RunDir) -> dict[str, Any]:
    """Re-run the greedy rollouts from a finished run's saved tables."""
    from neatq_jax.experiments import load

    cfg, _ = load(run.file("config.toml"))
    env, qp = env_params(cfg), q_params(cfg)
    try:
        tables = np.load(run.file("qtable.npy"))
        keys = np.load(run.file("learner_keys.npy"))
    except OSError:
        raise C.ConfigError(
            f"{run.path}: no saved table (qtable.npy); did the run finish?"
        ) from None
    per_learner, _ = evaluate_tables(tables.reshape(tables.shape[0], -1), keys, env, qp)
    return {
        "task": "pendulum_qtable",
        **_aggregate(per_learner),
        "per_learner": per_learner,
    }

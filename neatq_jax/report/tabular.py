"""The tabular learner's figures (thesis ch. 3), per learner: the value function
(Fig 3.3), the policy with the greedy trajectory on it (Fig 3.4), θ(t) of the
greedy run (Fig 3.5) and the de-parameterised phase plot (Fig 3.6)."""

from __future__ import annotations

from pathlib import Path

from neatq_jax.physics import pendulum as phys
from neatq_jax.report import pendulum
from neatq_jax.report.document import Section
from neatq_jax.report.rundata import Run
from neatq_jax.tasks import pendulum as task


def learner_section(run: Run, r: int, out: Path) -> Section:
    """The four figures of learner ``r``."""
    grid = pendulum.table_grid(run.qtable[r])
    trace = run.learner_traces[r]
    trace.key = "greedy"
    physics = phys.PendulumParams(**run.cfg["pendulum"])
    tag = f"learner {r}"
    metrics = run.summary["per_learner"][r]
    sec = Section(f"Learner {r} (Figs 3.3–3.6)",
                  f"Greedy rollout from rest: swings up and balances 10 s: "
                  f"{'yes' if metrics.get('success') else 'no'}.")
    sec.figures += [
        pendulum.value_figure(
            grid, f"Fig 3.3: value function max_a Q, {tag}", out,
            f"fig3_3_value_function_learner{r}.png",
            "Value function max_a Q over the table's 60 angle × 61 velocity bins "
            "(angle bin 0, the wrap-around gap, is drawn at both ends; the edge "
            "velocity bins hold everything beyond ±8 rad/s) (thesis Fig 3.3)."),
        pendulum.policy_figure(
            grid, list(task.PendulumTask.action_names), trace,
            f"Fig 3.4: greedy policy, {tag}", out, f"fig3_4_policy_learner{r}.png",
            "Greedy action of each table state, with the greedy rollout from rest "
            "drawn on it (black; θ wrapped to ±π); grey states tie (often never "
            "visited) and the greedy policy breaks the tie at random (thesis Fig "
            "3.4)."),
        pendulum.theta_figure(
            trace, f"Fig 3.5: θ(t) of the greedy run, {tag}", out,
            f"fig3_5_theta_learner{r}.png",
            "θ(t) of the greedy rollout from rest; dashed: upright (±π), grey: the "
            "±30° band of the success test (thesis Fig 3.5)."),
        pendulum.phase_figure(
            trace, physics, f"Fig 3.6: phase plot, {tag}", out,
            f"fig3_6_phase_learner{r}.png",
            "De-parameterised phase plot of the greedy rollout: θ̇/ω against θ, "
            "coloured by time in small-angle periods Tp = 2π/ω (thesis Fig 3.6)."),
    ]
    return sec


def tabular_sections(run: Run, out: Path) -> list[Section]:
    """One section per learner."""
    return [learner_section(run, r, out) for r in range(run.qtable.shape[0])]

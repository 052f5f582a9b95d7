"""The report's tables: one run's results beside the thesis, and the aggregate
of several runs (mean ± sd and min–max over the runs, beside the thesis row).

Every number comes from ``summary.json`` (formatted by
:func:`~.document.fmt`: 4 significant digits); nothing is recomputed here.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from typing import Any

import numpy as np

from neatq_jax.report.document import Table, fmt


@dataclasses.dataclass(frozen=True)
class Metric:
    """A summary value: its label, its key path and the thesis' key for it."""

    label: str
    path: tuple[str, ...]
    thesis: str | None = None


def lookup(summary: dict[str, Any], path: tuple[str, ...]) -> Any:
    """``summary[path[0]][path[1]]...``, or None where a key is absent."""
    value: Any = summary
    for key in path:
        if not isinstance(value, dict):
            return None
        value = value.get(key)
    return value


def m(label: str, *path: str, thesis: str | None = None) -> Metric:
    """Shorthand for a :class:`Metric`."""
    return Metric(label, tuple(path), thesis)


# How often the padded sizes bound the run (docs/model.md §3); "–" for runs
# from before it was recorded.
CAPACITY = [
    m("species slots full: genomes put in the closest species", "capacity",
      "species_overflow", "count"),
    m("genomes full: add-node mutations skipped", "capacity", "skipped_add_node",
      "count"),
    m("genomes full: add-connection mutations skipped", "capacity",
      "skipped_add_connection", "count"),
]
NEATQ_RUN = [
    m("solved", "solved"), m("success test", "success_test"),
    m("generation solved", "generation_solved", thesis="generation_solved"),
    m("generations run", "generations_run"), m("population", "pop_size"),
    m("episodes", "episodes"), m("env steps", "env_steps"),
    m("hidden nodes", "hidden_nodes", thesis="hidden_nodes"),
    m("enabled connections", "enabled_connections", thesis="enabled_connections"),
    m("wall time [s] (thesis: MATLAB)", "wall_time_s", thesis="matlab_time_s"),
    m("compile time [s]", "compile_time_s"), *CAPACITY,
    m("forward passes that ran the relaxation's whole cap", "capped_relaxations"),
    m("on-line return (mean of every learning episode)", "online_return"),
    m("selection groups' balance (mean / slowest group's loop steps)",
      "group_balance"),
]
WALKER_EPISODE = [
    m("heel strikes", "heel_strikes", thesis="heel_strikes"),
    m("distance [m]", "distance_m", thesis="distance_m"),
    m("speed, last 20 steps [m/s]", "mean_speed_last20_mps",
      thesis="mean_speed_last20_mps"),
    m("top speed [m/s]", "top_speed_mps", thesis="top_speed_mps"),
    m("v / √(g L1)", "dimensionless_speed", thesis="dimensionless_speed"),
    m("step length / L1 (thesis ≈ 0.25)", "mean_step_length_L1"),
    m("hip distance [m]", "hip_distance_m"), m("duration [s]", "duration_s"),
    m("return", "return"), m("env steps", "env_steps"),
]
SWING_UP = [  # a pendulum rollout's thesis metrics (tabular and NEAT+Q)
    m("zero-torque fraction", "zero_torque_fraction", thesis="zero_torque_fraction"),
    m("5 % settling time [s]", "settling_time_s", thesis="settling_time_s"),
    m("first within 5 % [s]", "first_reach_5pct_s"),
    m("oscillation centre [rad]", "oscillation_centre_rad",
      thesis="oscillation_centre_rad"),
]
PENDULUM_EPISODE = [
    m("10 s within ±30° of upright", "success"),
    m("longest upright stretch [s]", "longest_upright_s"), *SWING_UP,
    m("return", "return"), m("env steps", "env_steps"),
]
GENERIC_EPISODE = [m("success", "success"), m("return", "return"),
                   m("env steps", "env_steps")]
FROZEN = [
    m("played alone (one episode, one lane): success", "alone", "success"),
    m("played alone: env steps", "alone", "env_steps"),
    m("exploring: success rate", "exploring", "success_rate"),
    m("exploring: ε", "exploring", "epsilon"),
    m("exploring: mean return", "exploring", "mean_return"),
    m("perturbed starts: success rate", "perturbed", "success_rate"),
    m("perturbed starts: mean return", "perturbed", "mean_return"),
    m("perturbed starts: mean steps", "perturbed", "mean_steps"),
]
XOR_RUN = [
    m("solved", "solved"), m("generation solved", "generation_solved"),
    m("generations run", "generations_run"), m("population", "pop_size"),
    m("evaluations", "evaluations"), m("hidden nodes", "hidden_nodes"),
    m("enabled connections", "enabled_connections"), m("fitness (max 16)", "fitness"),
    m("outputs on 00, 01, 10, 11", "outputs"), m("wall time [s]", "wall_time_s"),
    *CAPACITY,
]
TABULAR_RUN = [
    m("episodes per learner", "episodes_per_learner"), m("learners", "learners"),
    m("learners that swing up and balance", "success_count"),
    m("env steps", "env_steps"), m("env steps per s", "env_steps_per_s"),
    m("wall time [s] (thesis: C++)", "wall_time_s", thesis="cpp_time_s"),
]
LEARNER = [
    m("swings up, balances 10 s", "success"), *SWING_UP,
    m("greedy return", "greedy_return"),
]
EPISODE_METRICS = {"walker": WALKER_EPISODE, "pendulum": PENDULUM_EPISODE,
                   "generic": GENERIC_EPISODE}


def thesis_cell(thesis: dict[str, Any], key: str | None) -> str:
    """The thesis' value for ``key``, blank where the thesis gives none."""
    return fmt(thesis[key]) if key and key in thesis else ""


def _thesis(summary: dict[str, Any], metric: Metric) -> str:
    return thesis_cell(summary.get("thesis") or {}, metric.thesis)


def run_table(summary: dict[str, Any], metrics: list[Metric], title: str) -> Table:
    """``metric | this run | thesis`` for one run."""
    rows = [[x.label, fmt(lookup(summary, x.path)), _thesis(summary, x)]
            for x in metrics]
    return Table(["metric", "this run", "thesis"], rows, title)


def episode_table(summary: dict[str, Any], kind: str) -> Table:
    """``metric | solving episode | greedy | thesis`` of a NEAT+Q run."""
    rows = [[x.label, fmt(lookup(summary, ("solving_episode", *x.path))),
             fmt(lookup(summary, ("greedy", *x.path))), _thesis(summary, x)]
            for x in EPISODE_METRICS[kind]]
    return Table(["metric", "solving episode", "greedy (frozen)", "thesis"], rows,
                 "Episodes of the saved network",
                 "The solving episode learns online and explores (ε-greedy), as the "
                 "thesis reports it; the greedy one is the saved network frozen "
                 "(ε = 0, no learning) from the task's start.")


def learner_table(summary: dict[str, Any]) -> Table:
    """The tabular learners' greedy rollouts: thesis, each learner, mean ± std."""
    header = ["learner", *(x.label for x in LEARNER)]
    rows = [["thesis", *(_thesis(summary, x) for x in LEARNER)]]
    for r, learner in enumerate(summary["per_learner"]):
        rows.append([str(r), *(fmt(lookup(learner, x.path)) for x in LEARNER)])
    stats = [f"{summary.get('success_count', '–')}/{summary.get('learners', '–')}"]
    for x in LEARNER[1:]:
        mean, std = summary.get(f"{x.path[0]}_mean"), summary.get(f"{x.path[0]}_std")
        stats.append(f"{fmt(mean)} ± {fmt(std)}")
    rows.append(["mean ± std", *stats])
    return Table(header, rows, "Greedy rollouts from rest, per learner",
                 "mean ± std as summary.json gives them (population std over the "
                 "learners that have a value).")


def values_of(summaries: list[dict[str, Any]], path: tuple[str, ...]) -> list[Any]:
    """``path`` in each summary (None where absent)."""
    return [lookup(s, path) for s in summaries]


def numeric(values: list[Any]) -> np.ndarray:
    """The finite numbers among ``values`` (booleans count as 0/1)."""
    out = [float(v) for v in values if isinstance(v, int | float)
           and math.isfinite(float(v))]
    return np.asarray(out, np.float64)


def stats(values: list[Any]) -> dict[str, Any]:
    """mean, sample sd (n − 1), min, max and n of the numbers among ``values``."""
    x = numeric(values)
    if x.size == 0:
        return {"mean": None, "sd": None, "min": None, "max": None, "n": 0}
    return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)) if x.size > 1
            else None, "min": float(x.min()), "max": float(x.max()), "n": int(x.size)}


def aggregate_table(labels: list[str], summaries: list[dict[str, Any]],
                    metrics: list[tuple[str, tuple[str, ...], str | None]],
                    thesis: dict[str, Any], title: str) -> Table:
    """Rows: thesis, each run, mean ± sd, min–max; one column per metric
    ``(label, path, thesis key)``."""
    header = ["run", *(label for label, _, _ in metrics)]
    rows = [["thesis", *(thesis_cell(thesis, key) for _, _, key in metrics)]]
    rows += [[label, *(fmt(lookup(s, path)) for _, path, _ in metrics)]
             for label, s in zip(labels, summaries, strict=True)]
    mean_row, range_row = ["mean ± sd"], ["min–max"]
    for _, path, _ in metrics:
        values = values_of(summaries, path)
        if all(isinstance(v, bool) for v in values if v is not None):
            mean_row.append(f"{sum(bool(v) for v in values)}/{len(values)}")
            range_row.append("")
            continue
        st = stats(values)
        count = f" (n = {st['n']})" if 0 < st["n"] < len(values) else ""
        mean_row.append(f"{fmt(st['mean'])} ± {fmt(st['sd'])}{count}")
        range_row.append(f"{fmt(st['min'])}–{fmt(st['max'])}" if st["n"] else "–")
    return Table(header, [*rows, mean_row, range_row], title)


def aggregate_csv(labels: list[str], summaries: list[dict[str, Any]],
                  metrics: list[tuple[str, tuple[str, ...], str | None]],
                  thesis: dict[str, Any]) -> str:
    """CSV text, one row per metric: metric, key, thesis, each run, mean, sd, min,
    max, n (full precision; empty where there is no value)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["metric", "key", "thesis", *labels, "mean", "sd", "min", "max",
                     "n"])
    for label, path, key in metrics:
        values = values_of(summaries, path)
        st = stats(values)
        writer.writerow([label, ".".join(path), _csv(thesis.get(key) if key else None),
                         *(_csv(v) for v in values),
                         *(_csv(st[k]) for k in ("mean", "sd", "min", "max", "n"))])
    return buf.getvalue()


def _csv(value: Any) -> str:
    if value is None or isinstance(value, dict | list):
        return ""
    if isinstance(value, bool):
        return str(int(value))
    return repr(value) if isinstance(value, float) else str(value)

"""The numbers of report.md are summary.json's; the aggregate of several runs is
their mean ± sd and min–max beside the thesis."""

import csv
import json
import shutil

import numpy as np
import pytest

from neatq_jax import cli
from neatq_jax.report import tables

from ._util import cell_matches, markdown_rows

# label in report.md → summary path, written out here rather than taken from
# the package, for the rows a reader of the thesis looks at first.
HEADLINE = {
    "walker": {"generation solved": ("generation_solved",),
               "hidden nodes": ("hidden_nodes",),
               "enabled connections": ("enabled_connections",)},
    "xor": {"generations run": ("generations_run",), "evaluations": ("evaluations",),
            "fitness (max 16)": ("fitness",)},
}


def _report(run_dir, kind):
    path = run_dir(kind)
    summary = json.loads((path / "summary.json").read_text())
    rows = markdown_rows((path / "report" / "report.md").read_text())
    return summary, rows


def _check(rows, label, column, value):
    assert label in rows, label
    assert cell_matches(rows[label][0][column], value), (label, rows[label][0], value)


@pytest.mark.parametrize("kind", ["walker", "pendulum", "generic"])
def test_neatq_report_shows_the_summary(run_dir, kind):
    summary, rows = _report(run_dir, kind)
    thesis = summary["thesis"]
    for metric in tables.NEATQ_RUN + tables.FROZEN:
        _check(rows, metric.label, 1, tables.lookup(summary, metric.path))
        if metric.thesis in thesis:
            _check(rows, metric.label, 2, thesis[metric.thesis])
        else:  # the thesis gives no number for it
            assert rows[metric.label][0][2] == "", metric.label
    # The episode table: solving episode, greedy, thesis.
    for metric in tables.EPISODE_METRICS[kind]:
        cells = rows[metric.label][-1]
        assert cell_matches(cells[1], tables.lookup(summary, ("solving_episode",
                                                              *metric.path)))
        assert cell_matches(cells[2], tables.lookup(summary, ("greedy", *metric.path)))
    for label, path in HEADLINE.get(kind, {}).items():
        _check(rows, label, 1, tables.lookup(summary, path))
    if kind == "walker":
        assert summary["solved"] and rows["heel strikes"][0][1] == str(
            summary["solving_episode"]["heel_strikes"])
        assert rows["heel strikes"][0][3] == "42"  # the thesis' 42 steps


def test_xor_report_shows_the_summary(run_dir):
    summary, rows = _report(run_dir, "xor")
    for metric in tables.XOR_RUN:
        value = tables.lookup(summary, metric.path)
        if isinstance(value, list):
            cells = rows[metric.label][0][1].split(", ")
            assert all(cell_matches(c, v) for c, v in zip(cells, value, strict=True))
        else:
            _check(rows, metric.label, 1, value)
    for label, path in HEADLINE["xor"].items():
        _check(rows, label, 1, tables.lookup(summary, path))


def test_tabular_report_shows_every_learner(run_dir):
    summary, rows = _report(run_dir, "tabular")
    for r, learner in enumerate(summary["per_learner"]):
        cells = rows[str(r)][0]
        for i, metric in enumerate(tables.LEARNER, 1):
            assert cell_matches(cells[i], learner[metric.path[0]]), (r, metric.label)
    thesis = rows["thesis"][0]
    assert cell_matches(thesis[2], summary["thesis"]["zero_torque_fraction"])
    mean = rows["mean ± std"][0]
    assert mean[2].split(" ± ")[0] == f"{summary['zero_torque_fraction_mean']:.4g}"


def _copies(local_runs, kind, tmp_path):
    """Two seeds' runs side by side in tmp_path/runs (without their reports)."""
    dirs = []
    for seed in (0, 1):
        dst = tmp_path / "runs" / f"seed{seed}"
        shutil.copytree(local_runs(kind, seed), dst,
                        ignore=shutil.ignore_patterns("report", "checkpoints"))
        dirs.append(dst)
    return dirs


def _aggregate_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("kind", ["xor", "tabular"])
def test_aggregate_is_the_mean_of_the_runs(local_runs, tmp_path, capsys, kind):
    dirs = _copies(local_runs, kind, tmp_path)
    capsys.readouterr()  # the runs' own training output
    assert cli.main(["report", *map(str, dirs)]) == 0
    out = tmp_path / "runs" / "report"  # the default: report/ in the common parent
    assert capsys.readouterr().out.strip() == f"neatq: wrote {out / 'index.html'}"
    summaries = [json.loads((d / "summary.json").read_text()) for d in dirs]
    if kind == "tabular":  # the learner table aggregates every learner
        summaries = [p for s in summaries for p in s["per_learner"]]
    name = "aggregate_learners.csv" if kind == "tabular" else "aggregate.csv"
    rows = _aggregate_rows(out / name)
    labels = {m.label for m in (tables.LEARNER if kind == "tabular" else
                                tables.XOR_RUN)}
    assert {r["metric"] for r in rows} <= labels
    assert rows
    for row in rows:
        values = [tables.lookup(s, tuple(row["key"].split("."))) for s in summaries]
        numbers = np.asarray([float(v) for v in values if v is not None], np.float64)
        if numbers.size == 0:
            assert row["mean"] == ""
            continue
        np.testing.assert_allclose(float(row["mean"]), numbers.mean(), rtol=1e-12)
        np.testing.assert_allclose(float(row["min"]), numbers.min(), rtol=1e-12)
        np.testing.assert_allclose(float(row["max"]), numbers.max(), rtol=1e-12)
        if numbers.size > 1:
            np.testing.assert_allclose(float(row["sd"]), numbers.std(ddof=1),
                                       rtol=1e-12)
    md = markdown_rows((out / "report.md").read_text())
    assert len(md["mean ± sd"]) == len(md["thesis"])  # one per table
    for d in dirs:
        assert (out / "runs" / d.name / "index.html").is_file()
    assert (out / ("learning.png" if kind == "tabular" else "fitness.png")).is_file()

"""Bad input to ``neatq report`` is one line ``neatq: error: ...`` and exit 2,
and no report is left behind, not even half of one."""

import json
import shutil

import numpy as np
import pytest

from neatq_jax import cli
from neatq_jax.report import build, curves


def _copy(src, dst):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("report", "checkpoints"))
    return dst


def _breakers():
    """name → (kind, how to break a copy of its run, expected text)."""
    def rm(name):
        return lambda d: (d / name).unlink()

    def write(name, text):
        return lambda d: (d / name).write_text(text)

    def bad_gene(d):
        data = json.loads((d / "solution.json").read_text())
        data["genes"][0]["to"] = 999
        (d / "solution.json").write_text(json.dumps(data))

    return {
        "no config": ("tabular", rm("config.toml"), "not a run directory"),
        "no summary": ("tabular", rm("summary.json"), "no summary.json"),
        "summary not JSON": ("xor", write("summary.json", "{"), "summary.json: unread"),
        "summary of another task": ("xor", write("summary.json", '{"task": "x"}'),
                                    "is for task 'x'"),
        "metrics not JSON": ("tabular", write("metrics.jsonl", "{oops\n"),
                             "line 1 is not JSON"),
        "metrics empty": ("xor", write("metrics.jsonl", ""), "recorded no step"),
        "trajectory columns": ("tabular", write("trajectory.csv", "a,b\n1,2\n"),
                               "columns a,b; expected learner,t,theta"),
        "trajectory text": ("tabular", write(
            "trajectory.csv", "learner,t,theta,theta_dot,torque\n0,x,1,2,3\n"),
            "not a numeric table"),
        "qtable shape": ("tabular", lambda d: np.save(d / "qtable.npy",
                                                      np.zeros((2, 3), np.float32)),
                         "expected float32 [2, 60, 61, 3]"),
        "no solution": ("xor", rm("solution.json"), "no solution.json"),
        "gene to unknown node": ("xor", bad_gene, "links a node that is not listed"),
        "config not TOML": ("xor", write("config.toml", "task = "), "malformed TOML"),
    }


def _assert_one_error(capsys, rc, needle):
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("neatq: error: ") and err.count("\n") == 1, err
    assert needle in err, err


def _assert_nothing_written(parent):
    assert not [p.name for p in parent.rglob("*") if ".report." in p.name
                or p.name == "report"]


@pytest.mark.parametrize("case", sorted(_breakers()))
def test_broken_run_is_one_line_and_no_report(local_runs, tmp_path, capsys, case):
    kind, breaker, needle = _breakers()[case]
    run = _copy(local_runs(kind), tmp_path / "run")
    breaker(run)
    _assert_one_error(capsys, cli.main(["report", str(run)]), needle)
    _assert_nothing_written(tmp_path)


def test_not_a_directory_mixed_tasks_and_twice(local_runs, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    _assert_one_error(capsys, cli.main(["report", str(tmp_path / "file")]),
                      "not a directory")
    _assert_one_error(capsys, cli.main(["report", str(tmp_path)]),
                      "not a run directory (no config.toml)")
    a = _copy(local_runs("tabular"), tmp_path / "a")
    b = _copy(local_runs("xor"), tmp_path / "b")
    _assert_one_error(capsys, cli.main(["report", str(a), str(b)]),
                      "runs of different tasks")
    _assert_one_error(capsys, cli.main(["report", str(a), str(a)]), "given twice")
    _assert_nothing_written(tmp_path)


def test_out_that_is_not_a_report_is_refused(local_runs, tmp_path, capsys):
    run = _copy(local_runs("xor"), tmp_path / "run")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    _assert_one_error(capsys, cli.main(["report", str(run), "--out", str(mine)]),
                      "is not a neatq report")
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    # Nor is the run directory itself ever replaced.
    _assert_one_error(capsys, cli.main(["report", str(run), "--out", str(run)]),
                      "is not a neatq report")
    assert (run / "summary.json").is_file()


def test_a_failure_while_drawing_keeps_the_earlier_report(local_runs, tmp_path,
                                                          monkeypatch, capsys):
    run = _copy(local_runs("xor"), tmp_path / "run")
    assert cli.main(["report", str(run)]) == 0
    before = {p.name: p.read_bytes() for p in (run / "report").iterdir()}

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(curves, "fitness_figure", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        build.build_report([run])
    assert {p.name: p.read_bytes() for p in (run / "report").iterdir()} == before
    assert [p.name for p in run.iterdir() if ".report." in p.name] == []

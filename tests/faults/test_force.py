"""``--force`` starts clean: nothing of the previous run is left next to the new
one, in the same task or another; files of the user's own stay."""

import json

from faults._common import (
    SMOKE_XOR,
    assert_clean,
    copy_run,
    neatq,
    summary,
)
from neatq_jax.rundir import ARTEFACTS
from neatq_jax.runlock import LOCK_NAME


def test_every_file_a_run_writes_is_one_force_removes(xor_run, qtable_run,
                                                      toy_solved):
    """The artefact registry is complete (a new artefact must be added to
    rundir.ARTEFACTS, or --force would leave it behind)."""
    for run in (xor_run, qtable_run, toy_solved):
        names = {p.name for p in run.iterdir()}
        assert names - {LOCK_NAME} <= set(ARTEFACTS), (run, names)


def test_force_after_a_solved_run_keeps_none_of_it(tmp_path, capfd, toy_solved,
                                                   toy_config):
    run = copy_run(toy_solved, tmp_path / "run")
    assert summary(run)["solved"] and (run / "solving_episode.csv").is_file()
    (run / "notes.txt").write_text("mine")
    # The same task, not solving this time (target_return = 100).
    assert_clean(neatq(capfd, "train", toy_config, "--out", run, "--force",
                       "--quiet"))
    assert not summary(run)["solved"]
    assert not (run / "solving_episode.csv").exists()
    assert json.loads((run / "solution.json").read_text())["kind"] == "best"
    assert (run / "notes.txt").read_text() == "mine"
    result = neatq(capfd, "evaluate", run)
    assert_clean(result)
    assert json.loads(result.out)["network"] == "best"  # the new run's network


def test_force_across_tasks_removes_the_other_tasks_artefacts(tmp_path, capfd,
                                                              qtable_run):
    run = copy_run(qtable_run, tmp_path / "run")
    for name in ARTEFACTS:  # and the temp files of interrupted writes
        if (run / name).is_file():
            (run / f".{name}.tmp").write_bytes(b"partial")
    assert_clean(neatq(capfd, "train", SMOKE_XOR, "--out", run, "--force",
                       "--quiet"))
    left = {p.name for p in run.iterdir()}
    assert left == {"config.toml", "metrics.jsonl", "summary.json", "checkpoints",
                    "solution.json", LOCK_NAME}, left
    assert summary(run)["task"] == "xor"
    assert_clean(neatq(capfd, "evaluate", run))

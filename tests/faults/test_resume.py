"""Resume after damage. A run that stopped before checkpoint 0 starts over; a
damaged metrics.jsonl falls back to the newest checkpoint that matches it, in
one warning line; what cannot be resumed is one line, with nothing changed."""

import json
import subprocess
import sys

import jax
import pytest

from faults._common import (
    SMOKE_QTABLE,
    SMOKE_XOR,
    assert_clean,
    assert_one_line,
    assert_same_run,
    copy_run,
    neatq,
    snapshot,
)
from neatq_jax import cli
from neatq_jax.experiments import xor
from neatq_jax.rundir import checkpoint_steps


def _dead_pid() -> int:
    """The pid of a process that has exited."""
    proc = subprocess.Popen([sys.executable, "-c", ""])
    proc.wait()
    return proc.pid


def test_a_run_killed_before_checkpoint_0_starts_over(tmp_path, capfd, xor_run):
    """What SIGKILL while compiling leaves: config.toml, a stale lock naming the
    dead process, the start of checkpoint 0's save."""
    run = tmp_path / "run"
    (run / "checkpoints" / "0.orbax-checkpoint-tmp").mkdir(parents=True)
    (run / "checkpoints" / "0.orbax-checkpoint-tmp" / "partial").write_bytes(b"x")
    (run / "config.toml").write_bytes((xor_run / "config.toml").read_bytes())
    (run / ".neatq.lock").write_text(f"{_dead_pid()}\n")
    again = neatq(capfd, "train", SMOKE_XOR, "--out", run)
    assert_one_line(again, "already holds a run", "--resume")
    assert_clean(neatq(capfd, "train", "--resume", run, "--quiet"))
    assert_same_run(run, xor_run)


def test_ctrl_c_while_compiling_says_how_to_continue(tmp_path, capfd, monkeypatch,
                                                      xor_run):
    run = tmp_path / "run"

    def interrupted(self):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(xor.XorProgram, "initial_state", interrupted)
        stopped = neatq(capfd, "train", SMOKE_XOR, "--out", run, "--quiet")
    assert_one_line(stopped, "interrupted", f"--resume {run}", code=130)
    assert_clean(neatq(capfd, "train", "--resume", run, "--quiet"))
    assert_same_run(run, xor_run)


def _cut_mid_line(run):
    data = (run / "metrics.jsonl").read_bytes()
    lines = data.splitlines(keepends=True)
    (run / "metrics.jsonl").write_bytes(b"".join(lines[:3]) + lines[3][:20])


def _damage_line_4(run):
    """One character of line 4 changed in place: same length, same lines."""
    lines = (run / "metrics.jsonl").read_bytes().splitlines(keepends=True)
    at = lines[3].index(b'"generation": 4') + len(b'"generation": ')
    lines[3] = lines[3][:at] + b"7" + lines[3][at + 1:]
    (run / "metrics.jsonl").write_bytes(b"".join(lines))


@pytest.mark.parametrize("damage,extra", [
    (_cut_mid_line, []),
    (_damage_line_4, []),
    (_cut_mid_line, ["--force"]),
], ids=["cut mid-line", "damaged in place", "cut, --force"])
def test_damaged_metrics_fall_back_to_the_checkpoint_that_matches(
        tmp_path, capfd, xor_run, damage, extra):
    run = copy_run(xor_run, tmp_path / "run")
    assert checkpoint_steps(run) == [3, 4, 5]
    damage(run)
    result = neatq(capfd, "train", "--resume", run, "--quiet", *extra)
    assert_clean(result)
    assert result.err.count("\n") == 1, result.err  # says so, in one line
    assert "resuming from checkpoint 3" in result.err, result.err
    assert "checkpoints.skipped" in result.err
    assert_same_run(run, xor_run)


def test_metrics_that_match_no_checkpoint_change_nothing(tmp_path, capfd, xor_run):
    run = copy_run(xor_run, tmp_path / "run")
    (run / "metrics.jsonl").unlink()
    before = snapshot(run)
    assert_one_line(neatq(capfd, "train", "--resume", run, "--quiet"), "matches none",
                    "--force")
    assert snapshot(run) == before


def test_all_checkpoints_corrupt_ends_in_one_error_line(tmp_path, capfd, xor_run):
    run = copy_run(xor_run, tmp_path / "run")
    for step in checkpoint_steps(run):
        for path in (run / "checkpoints" / str(step)).rglob("*"):
            if path.is_file():
                path.write_bytes(path.read_bytes()[:7])
    result = neatq(capfd, "train", "--resume", run, "--quiet")
    *warnings, last = result.err.splitlines()
    assert result.code == 2 and last.startswith("neatq: error: no usable checkpoint")
    assert len(warnings) == 3, result.err  # one per checkpoint, nothing else
    assert all(w.startswith("neatq: warning: checkpoint ") for w in warnings)
    assert_one_line(result._replace(err=last + "\n"))


def test_a_resume_cannot_shorten_a_run_or_change_its_task(tmp_path, capfd, xor_run):
    run = copy_run(xor_run, tmp_path / "run")
    before = snapshot(run)
    shorter = neatq(capfd, "train", "--resume", run, "--force", "--quiet", "--set",
                    "xor.generations=3")
    assert_one_line(shorter, "past the 3 generations", "cannot shorten")
    other = neatq(capfd, "train", "--resume", run, SMOKE_QTABLE, "--force",
                  "--quiet")
    assert_one_line(other, "holds a xor run", "cannot change the task")
    assert snapshot(run) == before
    assert not (run / "checkpoints.skipped").exists()


def test_default_run_directories_never_collide(tmp_path, capfd, monkeypatch):
    """Two runs started without --out in the same second get two directories."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli.time, "strftime", lambda _fmt: "20000101-000000")
    for _ in range(2):
        assert_clean(neatq(capfd, "train", SMOKE_XOR, "--quiet", "--set",
                           "xor.generations=1"))
    made = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert made == ["smoke_xor-20000101-000000", "smoke_xor-20000101-000000-2"]
    assert all((tmp_path / "runs" / name / "summary.json").is_file() for name in made)


def test_an_empty_out_is_refused(capfd):
    assert_one_line(neatq(capfd, "train", SMOKE_XOR, "--out", ""), "--out: empty")


def test_a_resume_under_another_jax_release_says_so(tmp_path, capfd, xor_run):
    """Bit-identical resumes hold within one jax release: a checkpoint another
    release saved resumes with one warning line; summary.json names the releases."""
    run = copy_run(xor_run, tmp_path / "run")
    for step in checkpoint_steps(run):
        path = run / "checkpoints" / str(step) / "meta" / "metadata"
        meta = json.loads(path.read_text())
        path.write_text(json.dumps({**meta, "jax_version": "0.9.0"}))
    result = neatq(capfd, "train", "--resume", run, "--quiet")
    assert_clean(result)
    assert result.err.splitlines() == [
        f"neatq: warning: the checkpoint was saved with jax 0.9.0 and this is jax "
        f"{jax.__version__}: the resumed run will not be bit-identical to one that "
        "ran through (XLA's rounding changes between releases)"], result.err
    versions = json.loads((run / "summary.json").read_text())["versions"]
    assert versions["jax"] == jax.__version__
    assert versions["jaxlib"] == jax.lib.__version__ and versions["neatq_jax"]
    quiet = neatq(capfd, "train", "--resume", copy_run(xor_run, tmp_path / "same"),
                  "--quiet")
    assert_clean(quiet)
    assert "jax" not in quiet.err, quiet.err

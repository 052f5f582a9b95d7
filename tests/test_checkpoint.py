"""Checkpoint and resume (issue 6): round trips, kill-and-resume, corruption, signals.

The run tests share one uninterrupted reference run of the smoke config cut into
8 chunks, and compare every resumed run with it: metrics.jsonl and summary.json
minus their wall-time fields, and the artefacts byte for byte.
"""

import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neatq_jax import cli
from neatq_jax import qtable as Q
from neatq_jax.checkpoint import (
    Checkpointer,
    CheckpointError,
    GracefulStop,
    RememberedInterrupt,
    checkpoint_steps,
)
from neatq_jax.rundir import RunDir, RunDirError

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke_qtable.toml"
CHUNKS = 8
SETS = [
    "--set",
    f"qlearning.episodes={CHUNKS * 1000}",
    "--set",
    "qlearning.chunk_episodes=1000",
]
ARTEFACTS = ("qtable.npy", "learner_keys.npy", "trajectory.csv")


def _train_cmd(out: Path) -> list[str]:
    """The CLI command of one (reference-sized) run into ``out``, as a process."""
    return [
        sys.executable,
        "-m",
        "neatq_jax.cli",
        "train",
        str(SMOKE),
        "--out",
        str(out),
        "--quiet",
        "--no-report",  # checkpoints are tested here, not the report
        *SETS,
    ]


def _lines(run: Path) -> int:
    """Lines in ``run``'s metrics.jsonl (0 before it exists)."""
    try:
        return (run / "metrics.jsonl").read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def _resume(run: Path, capsys, *extra: str) -> tuple[int, str]:
    """``neatq train --resume run`` in-process; (exit code, stderr)."""
    code = cli.main(["train", "--resume", str(run), "--quiet", "--no-report", *extra])
    return code, capsys.readouterr().err


def _without(record: dict, fields: list[str]) -> dict:
    """``record`` minus ``fields``."""
    return {k: v for k, v in record.items() if k not in fields}


def assert_same_run(got: Path, want: Path) -> None:
    """Everything but the wall-time fields equals the uninterrupted run."""
    summary = json.loads((want / "summary.json").read_text())
    wall = summary["wall_time_fields"]
    assert set(wall) == {"wall_time_s", "compile_time_s", "env_steps_per_s"}
    assert _without(json.loads((got / "summary.json").read_text()), wall) == (
        _without(summary, wall)
    )
    got_lines = (got / "metrics.jsonl").read_text().splitlines()
    want_lines = (want / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["episodes"] for x in got_lines] == [
        1000 * (i + 1) for i in range(CHUNKS)
    ]  # neither duplicated nor truncated
    assert [_without(json.loads(x), wall) for x in got_lines] == [
        _without(json.loads(x), wall) for x in want_lines
    ]
    for name in ARTEFACTS:
        assert (got / name).read_bytes() == (want / name).read_bytes(), name


class Stop(NamedTuple):
    """How a scenario stops its run: when (a predicate on the run dir) and how."""

    when: Callable[[Path], bool]
    signum: int
    delay_s: float = 0.0


STOPS = {
    # At a chunk boundary: checkpoint 3 is complete, chunk 4 about to start.
    "kill_boundary": Stop(lambda d: (d / "checkpoints" / "3").is_dir(), signal.SIGKILL),
    # Mid-chunk: chunks 1-2 are saved and chunk 3 (≈0.1-0.2 s) is running.
    "kill_mid_chunk": Stop(
        lambda d: (d / "checkpoints" / "2").is_dir(), signal.SIGKILL, 0.03
    ),
    "sigint": Stop(lambda d: _lines(d) >= 2, signal.SIGINT),
    "sigterm": Stop(lambda d: _lines(d) >= 2, signal.SIGTERM),
}


class Stopped(NamedTuple):
    """A run of the CLI stopped by a scenario of STOPS."""

    out: Path
    returncode: int
    stderr: str
    lines: int  # metrics.jsonl lines when it had exited


def _stop_runs(base: Path, procs: dict, errors: list) -> None:
    """Watch the runs and stop each as its scenario says (a thread)."""
    pending = dict(procs)
    end = time.monotonic() + 120
    try:
        while pending:
            assert time.monotonic() < end, f"timed out waiting for {list(pending)}"
            for name, proc in list(pending.items()):
                stop = STOPS[name]
                assert proc.poll() is None, f"{name}: the run ended before its stop"
                if stop.when(base / name):
                    time.sleep(stop.delay_s)
                    proc.send_signal(stop.signum)
                    del pending[name]
            time.sleep(0.003)
    except AssertionError as err:
        errors.append(str(err))
        for proc in procs.values():
            proc.kill()


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, dict[str, Stopped]]:
    """The uninterrupted reference run, and the four stopped runs of STOPS.

    The stopped runs are real CLI subprocesses, started together and stopped by
    a watcher thread while the reference (8 chunks of 1000 episodes, 2
    learners) runs in-process: the 2 CPU cores then stay busy.
    """
    base = tmp_path_factory.mktemp("runs")
    procs, logs = {}, {}
    for name in STOPS:
        logs[name] = open(base / f"{name}.stderr", "w+")
        # They inherit this process's XLA flags (tests/conftest.py), so their
        # numerics match the in-process reference and resumes.
        procs[name] = subprocess.Popen(
            _train_cmd(base / name), stdout=subprocess.DEVNULL, stderr=logs[name],
        )
    errors: list[str] = []
    watcher = threading.Thread(target=_stop_runs, args=(base, procs, errors))
    watcher.start()
    try:
        reference = base / "reference"
        code = cli.main(
            ["train", str(SMOKE), "--out", str(reference), "--quiet", "--no-report",
             *SETS]
        )
    finally:
        watcher.join()
        for proc in procs.values():
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert not errors, errors
    assert code == 0
    assert checkpoint_steps(reference) == [CHUNKS - 2, CHUNKS - 1, CHUNKS]  # keep 3
    stopped = {}
    for name, proc in procs.items():
        logs[name].seek(0)
        stopped[name] = Stopped(
            base / name, proc.returncode, logs[name].read(), _lines(base / name)
        )
        logs[name].close()
    return reference, stopped


@pytest.fixture(scope="module")
def reference(runs) -> Path:
    """The uninterrupted run's directory."""
    return runs[0]


def _copy(reference: Path, tmp_path: Path) -> Path:
    """A copy of the reference run dir to damage or resume."""
    dest = tmp_path / "run"
    shutil.copytree(reference, dest)
    return dest


# --- the Checkpointer itself -------------------------------------------------


def _state(seed: int) -> dict:
    """A state with every kind of leaf a trainer holds, from ``seed``."""
    rng = np.random.default_rng(seed)
    key = jax.random.key(seed)
    return {
        "tables": jnp.asarray(rng.normal(size=(4, Q.TABLE_SIZE)).astype(np.float32)),
        "keys": jax.random.key_data(jax.random.split(key, 4)),
        "typed_key": jax.random.fold_in(key, 7),
        "episodes": np.asarray(2**40 + seed, np.int64),  # beyond int32
        "counts": jnp.asarray(rng.integers(-5, 5, size=(3,)), jnp.int32),
        "flags": (np.asarray([True, False]), np.asarray(200, np.uint8)),
    }


def test_save_restore_round_trip_is_exact(tmp_path):
    """Leaves, dtypes (uint32 key data, int64, typed keys) and metadata."""
    run = RunDir.create(tmp_path / "run")
    cfg = {"task": "t", "checkpoint": {"keep": 2, "every": 2}}
    with Checkpointer(run, cfg) as ckpt:
        for step in range(5):
            run.append_metrics({"step": step})
            ckpt.save(step, _state(step), wall_time_s=1.5 * step, extra={"x": step})
        assert checkpoint_steps(run.path) == [2, 4]  # every 2, keep 2
    template = _state(99)
    with Checkpointer(run, cfg) as ckpt:
        got = ckpt.restore_latest(template)
    want = _state(4)
    assert got.step == 4
    assert jax.tree.structure(got.state) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got.state), jax.tree.leaves(want), strict=True):
        if jax.dtypes.issubdtype(w.dtype, jax.dtypes.prng_key):
            assert jax.random.key_impl(g) == jax.random.key_impl(w)
            g, w = jax.random.key_data(g), jax.random.key_data(w)
        assert np.asarray(g).dtype == np.asarray(w).dtype
        assert np.asarray(g).shape == np.asarray(w).shape
        assert np.array_equal(np.asarray(g), np.asarray(w))
    assert type(got.state["episodes"]) is np.ndarray  # numpy int64 stays numpy
    assert got.state["keys"].dtype == jnp.uint32
    meta = got.metadata
    assert meta["metrics_lines"] == 5 and meta["wall_time_s"] == 6.0
    assert meta["extra"] == {"x": 4} and meta["jax_version"] == jax.__version__
    assert len(meta["config_sha256"]) == 64 and "[checkpoint]" in meta["config_toml"]


def test_restore_is_strict_about_shapes(tmp_path, capsys):
    """A template of another shape is refused by name; nothing is moved."""
    run = RunDir.create(tmp_path / "run")
    with Checkpointer(run, {"checkpoint": {"keep": 3, "every": 1}}) as ckpt:
        ckpt.save(1, _state(1), wall_time_s=0.0)
        wrong = dict(_state(1), tables=jnp.zeros((2, Q.TABLE_SIZE), jnp.float32))
        with pytest.raises(CheckpointError, match=r"other sizes \(tables is \[4, "):
            ckpt.restore_latest(wrong)
    assert checkpoint_steps(run.path) == [1]  # nothing moved
    assert capsys.readouterr().err == ""  # a config's doing, not corruption


def test_rewind_refuses_a_metrics_file_cut_short(tmp_path):
    """Rewinding cuts extra lines; a file shorter than recorded is refused."""
    run = RunDir.create(tmp_path / "run")
    for i in range(3):
        run.append_metrics({"i": i})
    lines, nbytes = run.metrics_position()
    run.append_metrics({"i": 3})
    run.rewind_metrics(lines, nbytes)
    assert _lines(run.path) == 3
    with pytest.raises(RunDirError, match="recorded 4 lines"):
        run.rewind_metrics(4, nbytes + 9)


DISK_FULL = textwrap.dedent(
    """
    import json, resource, signal, sys
    import numpy as np, jax.numpy as jnp
    from neatq_jax.checkpoint import CheckpointError, Checkpointer, checkpoint_steps
    from neatq_jax.rundir import RunDir

    run = RunDir.create(sys.argv[1])
    rng = np.random.default_rng(0)
    big = lambda: {"t": jnp.asarray(rng.normal(size=(8, 10980)).astype(np.float32))}
    ckpt = Checkpointer(run, {"checkpoint": {"keep": 1, "every": 1}})
    first = big()
    ckpt.save(1, first, wall_time_s=0.0)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a kill
    resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, resource.RLIM_INFINITY))
    try:
        ckpt.save(2, big(), wall_time_s=0.0)
        error = None
    except CheckpointError as err:
        error = str(err)
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY,) * 2)
    got = ckpt.restore_latest({"t": jnp.zeros((8, 10980), jnp.float32)})
    print(json.dumps({
        "error": error,
        "steps": checkpoint_steps(run.path),
        "entries": sorted(p.name for p in (run.path / "checkpoints").iterdir()),
        "restored": got.step,
        "equal": bool((np.asarray(got.state["t"]) == np.asarray(first["t"])).all()),
    }))
    """
)


def test_full_disk_is_a_clear_error_and_keeps_earlier_checkpoints(tmp_path):
    """A save that hits EFBIG (RLIMIT_FSIZE) fails in one line; step 1 survives."""
    done = subprocess.run(
        [sys.executable, "-c", DISK_FULL, str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["error"] and "\n" not in out["error"], out
    assert "cannot write checkpoint 2" in out["error"]
    assert "File too large" in out["error"] and "intact" in out["error"]
    assert out["steps"] == [1] and out["entries"] == ["1"]  # tmp dir removed
    assert out["restored"] == 1 and out["equal"]
    assert done.stderr == ""  # orbax's traceback logging stays quiet


# --- resume through the CLI ---------------------------------------------------


@pytest.mark.parametrize("name", ["kill_boundary", "kill_mid_chunk"])
def test_sigkill_then_resume_equals_uninterrupted(tmp_path, capsys, runs, name):
    """SIGKILL at a chunk boundary or mid-chunk, then --resume."""
    reference, stopped = runs
    run = stopped[name]
    assert run.returncode == -signal.SIGKILL, run.stderr
    assert 2 <= run.lines < CHUNKS and not (run.out / "summary.json").exists()
    assert checkpoint_steps(run.out)[-1] in (run.lines - 1, run.lines)
    code, err = _resume(run.out, capsys)
    assert code == 0, err
    assert "neatq: error" not in err
    assert_same_run(run.out, reference)


@pytest.mark.parametrize("name,code", [("sigint", 130), ("sigterm", 143)])
def test_signal_saves_a_checkpoint_and_resume_completes(capsys, runs, name, code):
    """SIGINT/SIGTERM save the last chunk, exit 130/143, and resume."""
    reference, stopped = runs
    run = stopped[name]
    assert run.returncode == code, run.stderr
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith(f"neatq: stopped by {name.upper()} after ")
    assert last.endswith(
        f"; checkpoint saved; continue with: neatq train --resume {run.out}"
    )
    assert 2 <= run.lines < CHUNKS and not (run.out / "summary.json").exists()
    assert checkpoint_steps(run.out)[-1] == run.lines  # the last complete chunk
    got, err = _resume(run.out, capsys)
    assert got == 0, err
    assert_same_run(run.out, reference)


def _newest_state_file(run: Path) -> Path:
    """The largest data file of the newest checkpoint's state."""
    step_dir = run / "checkpoints" / str(checkpoint_steps(run)[-1]) / "state"
    return max((p for p in step_dir.rglob("*") if p.is_file()), key=os.path.getsize)


def _flip(run: Path) -> None:
    """Flip one byte in the middle of the newest checkpoint's data."""
    path = _newest_state_file(run)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # orbax restores this silently; the hash catches it
    path.write_bytes(bytes(data))


def _truncate(run: Path) -> None:
    """Cut the newest checkpoint's data file in half."""
    path = _newest_state_file(run)
    os.truncate(path, path.stat().st_size // 2)


def _unfinished(run: Path) -> None:
    """Make the newest checkpoint look like an interrupted save."""
    step = checkpoint_steps(run)[-1]
    ckpts = run / "checkpoints"
    os.rename(ckpts / str(step), ckpts / f"{step}.orbax-checkpoint-tmp")


CORRUPTIONS = {
    "flipped byte": (_flip, "unreadable or corrupt"),
    "truncated file": (_truncate, "unreadable or corrupt"),
    "save never finished": (_unfinished, "incomplete"),
}


@pytest.mark.parametrize("how", list(CORRUPTIONS))
def test_corrupt_latest_checkpoint_falls_back_to_previous(
    tmp_path, capsys, reference, how
):
    """A damaged newest step is skipped with a warning; the result is unchanged."""
    run = _copy(reference, tmp_path)
    damage, needle = CORRUPTIONS[how]
    damage(run)
    code, err = _resume(run, capsys)
    assert code == 0, err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert any(f"checkpoint {CHUNKS}" in w and needle in w for w in warnings), err
    assert f"resuming from checkpoint {CHUNKS - 1}" not in err  # --quiet
    assert checkpoint_steps(run)[-1] == CHUNKS  # chunk 8 redone and saved again
    assert_same_run(run, reference)
    if how != "save never finished":
        assert any((run / "checkpoints.skipped").iterdir())  # moved, not deleted


def test_resume_rewinds_metrics_written_after_the_checkpoint(
    tmp_path, capsys, reference
):
    """Lines after the checkpoint's (a kill before its save) are dropped."""
    # A kill between a chunk's metrics line and its checkpoint leaves an extra line.
    run = _copy(reference, tmp_path)
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"episodes": 9000, "partial": true}\n{"episo')
    code, err = _resume(run, capsys)
    assert code == 0, err
    assert_same_run(run, reference)


def test_config_mismatch_on_resume_is_refused_unless_forced(
    tmp_path, capsys, reference
):
    """Differing keys are named (exit 2) unless --force."""
    run = _copy(reference, tmp_path)
    before = (run / "config.toml").read_text()
    for extra, key in (
        (["--set", "qlearning.gamma=0.8"], "qlearning.gamma"),
        ([str(SMOKE)], "qlearning.episodes"),  # a CONFIG as well as --resume
    ):
        code, err = _resume(run, capsys, *extra)
        assert code == 2 and err.count("\n") == 1, err
        assert key in err and "--force" in err, err
    assert (run / "config.toml").read_text() == before
    # config.toml edited by hand: the checkpoint's own config hash catches it.
    (run / "config.toml").write_text(before.replace("gamma = 0.9", "gamma = 0.8"))
    code, err = _resume(run, capsys)
    assert code == 2 and err.count("\n") == 1 and "qlearning.gamma" in err, err
    code, err = _resume(run, capsys, "--force")
    assert code == 0, err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes_per_learner"] == CHUNKS * 1000


def test_forced_resume_that_changes_array_sizes_is_refused(
    tmp_path, capsys, reference
):
    """--force cannot resume with other array sizes: one line naming the array,
    exit 2, and the run dir (config, checkpoints, metrics) left as it was."""
    run = _copy(reference, tmp_path)
    before = {
        p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()
    }
    code, err = _resume(run, capsys, "--force", "--set", "qlearning.num_learners=3")
    assert code == 2 and err.count("\n") == 1, err
    assert "holds arrays of other sizes" in err and "[2, " in err and "[3, " in err
    assert "warning" not in err and "Traceback" not in err, err
    after = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert after == before


def test_resume_without_checkpoint_is_one_line_exit_2(tmp_path, capsys, reference):
    """Metrics but no checkpoint (they were deleted), or no run dir at all: one
    line, exit 2. (A run with no metrics yet starts over: tests/faults.)"""
    run = tmp_path / "run"
    run.mkdir()
    for name in ("config.toml", "metrics.jsonl"):
        shutil.copy(reference / name, run / name)
    code, err = _resume(run, capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith("neatq: error: ") and "no checkpoint" in err, err
    assert "--force" in err, err
    code, err = _resume(tmp_path, capsys)  # not a run dir at all
    assert code == 2 and err.count("\n") == 1 and "no config.toml" in err, err


def test_force_fresh_run_clears_old_checkpoints(tmp_path, reference):
    """--force over an old run drops its checkpoints too."""
    run = _copy(reference, tmp_path)
    RunDir.create(run, force=True)
    assert checkpoint_steps(run) == [] and not (run / "metrics.jsonl").exists()


def test_a_ctrl_c_lost_in_a_gc_callback_stops_the_loop_when_it_starts(monkeypatch):
    """Python drops a KeyboardInterrupt raised in a gc callback (JAX has one) and
    hands it to sys.unraisablehook; a remembered SIGINT is not printed there and
    is raised again when the training loop starts. Other unraisables pass on."""
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_type))

    def interrupt_during_collection(phase, _info):
        if phase == "start":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs here, inside the callback

    def fail_during_collection(phase, _info):
        if phase == "start":
            raise ValueError("not an interrupt")

    with RememberedInterrupt():
        for callback in (interrupt_during_collection, fail_during_collection):
            gc.callbacks.append(callback)
            try:
                gc.collect()  # no exception comes out of it
            finally:
                gc.callbacks.remove(callback)
        assert RememberedInterrupt.pending
        assert seen == [ValueError], seen
        with pytest.raises(KeyboardInterrupt), GracefulStop():
            pass

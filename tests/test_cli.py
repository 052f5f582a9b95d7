"""The ``neatq`` CLI: a smoke run, the run directory, and clean errors on bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from neatq_jax import cli
from neatq_jax import config as C
from neatq_jax.checkpoint import Checkpointer
from neatq_jax.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke_qtable.toml"


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    return str(path)


BASE = 'task = "pendulum_qtable"\n[qlearning]\nepisodes = 10\n'

BAD_CONFIGS = [
    (
        "unknown key",
        BASE + "epsilonn = 0.1\n",
        "qlearning.epsilonn",
        "did you mean 'epsilon'",
    ),
    ("unknown section", BASE + "[pendulm]\nmass = 1.0\n", "[pendulm]", "did you mean"),
    (
        "wrong type",
        BASE.replace("10", '"ten"'),
        "qlearning.episodes",
        "expected an integer",
    ),
    (
        "bool for int",
        BASE.replace("10", "true"),
        "qlearning.episodes",
        "expected an integer",
    ),
    ("episodes <= 0", BASE.replace("10", "0"), "qlearning.episodes", ">= 1"),
    ("epsilon > 1", BASE + "epsilon = 1.5\n", "qlearning.epsilon", "in [0.0, 1.0]"),
    ("negative mass", BASE + "[pendulum]\nmass = -1.0\n", "pendulum.mass", "> 0.0"),
    (
        "torque too big",
        BASE + "[pendulum]\nmax_torque = 200.0\n",
        "max_torque",
        "swing up",
    ),
    ("malformed toml", BASE + "gamma = = 0.9\n", "malformed TOML", "line"),
    ("unknown task", 'task = "pendulum_qtabel"\n', "unknown task", "did you mean"),
    ("missing task", "[qlearning]\nepisodes = 3\n", "task", "one of"),
    ("nan", BASE + "gamma = nan\n", "qlearning.gamma", "finite"),
]


@pytest.mark.parametrize(
    "text,needle,hint", [c[1:] for c in BAD_CONFIGS], ids=[c[0] for c in BAD_CONFIGS]
)
def test_bad_config_is_one_line_exit_2(tmp_path, capsys, text, needle, hint):
    code = cli.main(["train", _write(tmp_path, text), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("neatq: error: ") and err.count("\n") == 1, err
    assert needle in err and hint in err, err
    assert not (tmp_path / "run").exists()  # nothing half-written


BAD_ARGS = [
    ("missing file", ["train", "/nonexistent/x.toml"], "config file not found"),
    ("directory", ["train", "/tmp"], "is a directory"),
    (
        "set no equals",
        ["train", str(SMOKE), "--set", "qlearning.episodes"],
        "section.key=value",
    ),
    (
        "set bad key",
        ["train", str(SMOKE), "--set", "qlearning.nope=1"],
        "qlearning.nope",
    ),
    (
        "set bad value",
        ["train", str(SMOKE), "--set", "qlearning.gamma=2"],
        "qlearning.gamma",
    ),
    ("set deep path", ["train", str(SMOKE), "--set", "a.b.c=1"], "section.key"),
    ("negative seed", ["train", str(SMOKE), "--seed", "-1"], "--seed"),
    ("evaluate non-run", ["evaluate", "/tmp"], "not a run directory"),
    ("no config", ["train"], "give a CONFIG file, or --resume RUN_DIR"),
    ("resume non-run", ["train", "--resume", "/tmp"], "not a run directory"),
    (
        "resume missing dir",
        ["train", "--resume", "/nonexistent/run"],
        "not a run directory",
    ),
    (
        "resume with out",
        ["train", "--resume", "/tmp", "--out", "/tmp/x"],
        "not used with --resume",
    ),
]


@pytest.mark.parametrize(
    "argv,needle", [c[1:] for c in BAD_ARGS], ids=[c[0] for c in BAD_ARGS]
)
def test_bad_arguments_are_one_line_exit_2(capsys, argv, needle):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_console_script_runs_smoke_and_refuses_reuse(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "neatq_jax.cli",
        "train",
        str(SMOKE),
        "--out",
        str(out),
        "--set",
        "qlearning.episodes=600",
        "--set",
        "qlearning.chunk_episodes=300",
        "--no-report",  # tests/report/ checks the report a train run draws
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "300/600 episodes" in done.stderr  # progress between chunks
    # What follows the bar is said, not silent.
    assert "neatq: trained 600/600 episodes; evaluating the result" in done.stderr
    for name in (
        "config.toml",
        "metrics.jsonl",
        "summary.json",
        "qtable.npy",
        "trajectory.csv",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learners"] == 2 and len(summary["per_learner"]) == 2
    for key in (
        "wall_time_s",
        "env_steps",
        "env_steps_per_s",
        "success_count",
        "zero_torque_fraction_mean",
    ):
        assert key in summary
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["episodes"] for line in lines] == [300, 600]
    assert "episodes = 600" in (out / "config.toml").read_text()
    traj = (out / "trajectory.csv").read_text().splitlines()
    assert traj[0] == "learner,t,theta,theta_dot,torque"
    assert len(traj) == 1 + 2 * summary["steps_per_episode"]
    # A second run into the same directory is refused without a traceback.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2
    assert (
        again.stderr.strip().count("\n") == 0 and "already holds a run" in again.stderr
    )
    # evaluate re-runs the greedy rollouts from the saved tables.
    ev = subprocess.run(
        [sys.executable, "-m", "neatq_jax.cli", "evaluate", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)["per_learner"] == summary["per_learner"]


def test_help_on_every_command(capsys):
    for argv in (
        ["--help"],
        ["train", "--help"],
        ["evaluate", "--help"],
        ["tasks", "--help"],
    ):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 0
        assert "usage: neatq" in capsys.readouterr().out


WALKER = ROOT / "configs" / "walker_neatq.toml"
BAD_SETS = [
    ("population 1", WALKER, "neat.pop_size=1", "neat.pop_size: must be >= 2"),
    ("n_max too small", WALKER, "neat.n_max=10", "n_max=10 < inputs+bias+outputs=15"),
    ("dt zero", WALKER, "walker.dt=0", "walker.dt: must be > 0.0"),
    ("probability", WALKER, "neat.p_add_node=1.5", "neat.p_add_node"),
    ("td rule", WALKER, "neatq.td_update=adam", "one of 'seed', 'autodiff'"),
    ("episodes", WALKER, "neatq.episodes_per_individual=0", ">= 1"),
    ("xor generations", ROOT / "configs/xor_neat.toml", "xor.generations=-3", ">= 1"),
    ("groups vs lanes", WALKER, "neatq.lanes=99", "99 lanes cannot be split evenly"),
    ("groups vs pop", ROOT / "configs/pendulum_neatq.toml", "neatq.groups=3",
     "pop_size 10000 is not a multiple of groups 3"),
    ("groups zero", WALKER, "neatq.groups=0", "neatq.groups: must be >= 1"),
    # The initial weight range and the mutation width are separate (SPEC §3).
    ("init weights zero", WALKER, "neat.init_weight_range=0",
     "init_weight_range=0.0 must be in (0, weight_cap=8.0]"),
    ("init weights past cap", ROOT / "configs/xor_neat.toml",
     "neat.init_weight_range=9", "init_weight_range=9.0 must be in (0, weight_cap"),
    ("mutation width", WALKER, "neat.weight_range=-1",
     "neat.weight_range: must be >= 0"),
    ("score", WALKER, "neatq.score=frozen", "one of 'learning', 'greedy'"),
    ("success", WALKER, "neatq.success=offline", "one of 'online', 'greedy'"),
    ("trace decay", WALKER, "neatq.trace_decay=1.5",
     "neatq.trace_decay: must be in [0.0, 1.0]"),
    ("perturbed scale", WALKER, "neatq.greedy_perturbed_scale=0",
     "neatq.greedy_perturbed_scale: must be > 0.0"),
    ("confirm without perturbed", WALKER, "neatq.greedy_confirm=100",
     "neatq.greedy_confirm: it confirms the perturbed test"),
]


@pytest.mark.parametrize("config,override,needle", [c[1:] for c in BAD_SETS],
                         ids=[c[0] for c in BAD_SETS])
def test_bad_values_in_every_experiment(tmp_path, capsys, config, override, needle):
    out = tmp_path / "run"
    assert cli.main(["train", str(config), "--set", override, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not out.exists()


def test_a_trace_with_the_autodiff_rule_is_one_line(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", str(WALKER), "--set", "neatq.trace_decay=0.5", "--set",
            "neatq.td_update=autodiff", "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'needs td_update = "seed"' in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "value, rc, needle",
    [("3", 0, "3"), ("abc", 2, "NEATQ_HOST_DEVICES must be a positive integer"),
     ("0", 2, "got '0'")],
)
def test_cli_sets_host_devices_before_jax(value, rc, needle):
    # The CLI gives JAX one host device per core (or NEATQ_HOST_DEVICES) so that
    # selection groups run in parallel; a bad value is a one-line error.
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["NEATQ_HOST_DEVICES"] = value
    code = "import neatq_jax.cli, jax; print(jax.device_count())"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == rc
    out = done.stdout if rc == 0 else done.stderr
    assert needle in out and len(out.strip().splitlines()) == 1


def test_console_runs_keep_a_compilation_cache(tmp_path):
    # A real console run writes compiled programs into NEATQ_CACHE_DIR.
    # XLA's default flags, not the suite's fast ones: only programs that take
    # 0.5 s or more to compile are cached, and at backend level 0 the tabular
    # programs compile in about that (the test failed at level 0 on a clean clone).
    base = {k: v for k, v in os.environ.items()
            if k not in ("JAX_COMPILATION_CACHE_DIR", "NEATQ_CACHE_DIR", "XLA_FLAGS")}
    out, cache = tmp_path / "run", tmp_path / "own"
    cmd = [sys.executable, "-m", "neatq_jax.cli", "train", str(SMOKE), "--out",
           str(out), "--quiet", "--no-report", "--set", "qlearning.episodes=300",
           "--set", "qlearning.chunk_episodes=300"]
    done = subprocess.run(cmd, env={**base, "NEATQ_CACHE_DIR": str(cache)},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (out / "summary.json").is_file()
    assert any(cache.iterdir()), cache


@pytest.mark.parametrize("env, where", [
    ({"NEATQ_CACHE_DIR": "own"}, "own"),
    ({"XDG_CACHE_HOME": "xdg"}, "xdg/neatq_jax/xla"),
    ({"HOME": "home"}, "home/.cache/neatq_jax/xla"),
    ({"NEATQ_CACHE_DIR": "", "XDG_CACHE_HOME": "off"}, None),  # turned off
    ({"JAX_COMPILATION_CACHE_DIR": "users", "NEATQ_CACHE_DIR": "own"}, "users"),
])
def test_the_compilation_cache_directory_follows_the_environment(
        tmp_path, monkeypatch, env, where):
    # The console's choice of directory (the run above checks it gets entries).
    for key in ("JAX_COMPILATION_CACHE_DIR", "NEATQ_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(key, raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, str(tmp_path / value) if value else "")
    before = (jax.config.jax_compilation_cache_dir,
              jax.config.jax_persistent_cache_min_compile_time_secs)
    try:
        got = cli.enable_compilation_cache()
        want = None if where is None else str(tmp_path / where)
        assert got == want
        if "JAX_COMPILATION_CACHE_DIR" in env:  # the user's own: left to JAX
            assert jax.config.jax_compilation_cache_dir == before[0]
            assert not (tmp_path / "own").exists()
        elif want is not None:
            assert jax.config.jax_compilation_cache_dir == want
            assert Path(want).is_dir()
        else:
            assert jax.config.jax_compilation_cache_dir == before[0]
            assert not (tmp_path / "off").exists()
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])


def test_only_a_failure_after_checkpointing_pays_a_full_collection(tmp_path, capsys,
                                                                   monkeypatch):
    """A failing command collects garbage (to finalise orbax's leftovers quietly)
    only if it opened a checkpoint manager: in a process with many compiled
    programs a full collection costs a good part of a second."""
    collected = []
    monkeypatch.setattr(cli.gc, "collect", lambda *a: collected.append(a) or 0)
    assert cli.main(["evaluate", str(tmp_path)]) == 2  # not a run
    assert collected == []

    def train_that_checkpoints_then_fails(args):
        Checkpointer(RunDir.create(tmp_path / "run"), {})._mgr()
        raise C.ConfigError("the disk is full")

    monkeypatch.setattr(cli, "_train", train_that_checkpoints_then_fails)
    assert cli.main(["train", "xor"]) == 2
    assert len(collected) == 1
    assert capsys.readouterr().err.endswith("neatq: error: the disk is full\n")

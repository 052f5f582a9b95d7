"""Values that pass the schema but cannot run are refused before anything is
written: one line, exit 2, no run directory."""

import pytest

from faults._common import (
    SMOKE_NEATQ,
    SMOKE_QTABLE,
    SMOKE_XOR,
    WALKER,
    assert_one_line,
    neatq,
    neatq_process,
)
from neatq_jax import experiments, resources
from neatq_jax.experiments.neatq_program import compiled_groups, engine_config
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import base

OVERSIZE = [
    ("walker dt", WALKER, ["walker.dt=1e-300"], "steps"),
    ("walker seconds", WALKER, ["walker.episode_seconds=1e12"], "steps"),
    ("episodes 1e20", SMOKE_QTABLE, ["qlearning.episodes=100000000000000000000"],
     "qlearning.episodes"),
    ("episodes past int32", SMOKE_QTABLE, ["qlearning.episodes=3000000000"],
     "2,147,483,647"),
    ("episodes per individual", SMOKE_NEATQ,
     ["neatq.episodes_per_individual=10000000000000"], "steps per generation"),
    ("greedy starts", SMOKE_NEATQ,
     ["neatq.success=greedy", "neatq.greedy_episodes=100000000"],
     "steps per generation"),
    ("learners", SMOKE_QTABLE, ["qlearning.num_learners=1000000"],
     "qlearning.num_learners"),
    ("chunk memory", SMOKE_QTABLE,
     ["qlearning.episodes=1000000000", "qlearning.chunk_episodes=100000000"],
     "needs ~"),
    ("population 1e9", SMOKE_NEATQ, ["neat.pop_size=1000000000"], "per generation"),
    ("population memory", SMOKE_XOR, ["neat.pop_size=1000000000"], "needs ~"),
    ("node slots", SMOKE_XOR, ["neat.n_max=100000"], "needs ~"),
    ("autodiff unroll", SMOKE_NEATQ,
     ["neatq.td_update=autodiff", "neatq.autodiff_iters=1000000000"], "needs ~"),
    ("generations", SMOKE_NEATQ, ["neatq.generations=100000000000"],
     "neatq.generations"),
    ("xor generations", SMOKE_XOR, ["xor.generations=100000000000"],
     "xor.generations"),
    ("pendulum dt tiny", SMOKE_QTABLE, ["pendulum.gravity=1e300"], "steps"),
    ("pendulum dt zero", SMOKE_QTABLE,
     ["pendulum.gravity=1e308", "pendulum.mass=1e308"], "steps"),
    ("pendulum dt huge", SMOKE_NEATQ, ["pendulum.gravity=1e-9",
                                       "pendulum.max_torque=1e-12"], "steps"),
    ("section as a value", SMOKE_QTABLE, ["qlearning=5"], "is the section"),
]


@pytest.mark.parametrize("config,sets,needle", [c[1:] for c in OVERSIZE],
                         ids=[c[0] for c in OVERSIZE])
def test_oversize_values_are_refused_before_anything_is_written(
        tmp_path, capfd, config, sets, needle):
    out = tmp_path / "run"
    overrides = [arg for item in sets for arg in ("--set", item)]
    assert_one_line(neatq(capfd, "train", config, *overrides, "--out", out), needle)
    assert not out.exists()


def test_the_memory_limit_is_a_share_of_the_machine(tmp_path, capfd, monkeypatch):
    """NEATQ_MEMORY_FRACTION sets the share; a config over it names what to
    lower, and a malformed value is one line too."""
    monkeypatch.setenv("NEATQ_MEMORY_FRACTION", "1e-9")
    result = neatq(capfd, "train", SMOKE_XOR, "--out", tmp_path / "run")
    assert_one_line(result, "needs ~", "NEATQ_MEMORY_FRACTION=1e-09", "lower neat.")
    monkeypatch.setenv("NEATQ_MEMORY_FRACTION", "lots")
    assert_one_line(neatq(capfd, "train", SMOKE_XOR, "--out", tmp_path / "run"),
                    "NEATQ_MEMORY_FRACTION")
    assert not (tmp_path / "run").exists()
    # Commands that do not train do not plan memory: config prints, evaluate judges.
    monkeypatch.setenv("NEATQ_MEMORY_FRACTION", "1e-9")
    assert neatq(capfd, "config", SMOKE_XOR).code == 0


def test_the_estimate_covers_the_compiled_generation(toy_config, toy_run):
    """The NEAT+Q estimate is above what XLA allocates for the toy's compiled
    generation (already compiled by toy_run, so this is a cache hit)."""
    cfg, exp = experiments.load(toy_config)
    program = exp.program(cfg, RunDir(toy_run))
    program.initial_state()
    memory = compiled_groups(program._args0).memory_analysis()
    used = (memory.temp_size_in_bytes + memory.argument_size_in_bytes
            + memory.output_size_in_bytes)
    spec = base.episode_spec(program.task, program.params)
    estimate = resources.neatq_generation_bytes(program.neat, spec,
                                                engine_config(cfg), 0)
    assert used <= estimate <= 20 * used, (used, estimate)


def test_host_devices_are_bounded():
    result = neatq_process("tasks", env={"NEATQ_HOST_DEVICES": "100000",
                                         "XLA_FLAGS": ""}, timeout=120)
    assert_one_line(result, "NEATQ_HOST_DEVICES", "at most 1024")


def test_perturbed_episodes_are_bounded(capfd, toy_run):
    assert_one_line(neatq(capfd, "evaluate", toy_run, "--perturb", "1000000000"),
                    "--perturb")

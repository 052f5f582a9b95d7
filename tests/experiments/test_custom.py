"""Tasks from outside the thesis (neatq_jax.experiments.custom): gymnax
environments and user tasks, their config and their one-line errors."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from neatq_jax import cli, experiments
from neatq_jax import config as C
from neatq_jax.experiments import custom
from neatq_jax.tasks import base

ROOT = Path(__file__).resolve().parents[2]
gymnax = pytest.importorskip("gymnax", reason="the gymnax extra is not installed")


def _config(tmp_path: Path, text: str) -> str:
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    return str(path)


BAD_TASKS = [
    ("unknown gymnax", 'task = "gymnax:CartPol-v1"', "did you mean 'CartPole-v1'"),
    ("no module", 'task = "no_such_pkg.mod:task"',
     "cannot import 'no_such_pkg.mod' (ModuleNotFoundError: No module named "
     "'no_such_pkg'); it is looked up in the installed packages and the current "
     "directory, "),
    ("no attribute", 'task = "_tasks:Nothing"', "module '_tasks' has no 'Nothing'"),
    ("not a task", 'task = "_tasks:State"', "it lacks default_params, reset_env, "
     "step_env, num_actions"),
    ("continuous", 'task = "gymnax:Pendulum-v1"',
     "continuous actions; set [env] action_bins"),
    ("obs size", 'task = "gymnax:CartPole-v1"\n[observation]\nscaling = "clip"\n'
     "low = [-1.0, -1.0]\nhigh = [1.0, 1.0]\n",
     "observations have 4 entries, the config gives 2 and 2"),
    ("n_inputs", 'task = "gymnax:CartPole-v1"\n[neat]\nn_inputs = 5\n',
     "neat.n_inputs: the task's observations have 4, the config says 5"),
    ("unknown env key", 'task = "gymnax:CartPole-v1"\n[env]\ngravty = 9.0\n',
     "did you mean 'gravity'"),
    ("no target", 'task = "gymnax:Pendulum-v1"\n[env]\naction_bins = 3\n',
     "neatq.target_return: the task reports no info['success']"),
]


@pytest.mark.parametrize("text, needle", [c[1:] for c in BAD_TASKS],
                         ids=[c[0] for c in BAD_TASKS])
def test_bad_tasks_are_one_line_errors_before_anything_is_written(
        tmp_path, capsys, text, needle):
    out = tmp_path / "run"
    assert cli.main(["train", _config(tmp_path, text), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not out.exists()


def test_gymnax_task_follows_the_protocol_and_discretises_boxes():
    cfg, exp = experiments.load(_config_text('task = "gymnax:Pendulum-v1"\n'
                                             "[env]\naction_bins = 5\n"
                                             "[neatq]\ntarget_return = -200.0\n"))
    setup = custom.ForeignTask("gymnax:Pendulum-v1").setup(cfg)
    spec = base.episode_spec(setup.task, setup.params)
    assert spec.num_actions == 5 and spec.n_obs == 3 and spec.max_steps == 200
    assert setup.task.action_names[0] == "-2" and setup.task.action_names[-1] == "+2"
    assert spec.trace_fields == ("cos theta", "sin theta", "dtheta", "action",
                                 "reward")  # Gym's names; gymnax has none
    # Equal wrappers are one jit static argument.
    again = custom.ForeignTask("gymnax:Pendulum-v1").setup(cfg).task
    assert again == setup.task and hash(again) == hash(setup.task)
    obs, state = setup.task.reset(jax.random.key(0), setup.params)
    _, _, reward, term, trunc, info = setup.task.step(jax.random.key(1), state,
                                                      4, setup.params)
    assert obs.shape == (3,) and np.isfinite(float(reward))
    assert "final_observation" in info


def _config_text(text: str) -> str:
    import tempfile

    path = Path(tempfile.mkdtemp()) / "cfg.toml"
    path.write_text(text)
    return str(path)


def test_cartpole_trains_resumes_and_evaluates(tmp_path, capsys):
    out = tmp_path / "cartpole"
    small = ["--set", "neat.pop_size=20", "--set", "neatq.greedy_episodes=2",
             "--set", "neatq.episodes_per_individual=2"]
    cfg = str(ROOT / "configs" / "gymnax_cartpole.toml")
    assert cli.main(["train", cfg, "--out", str(out), "--quiet", "--no-report",
                     *small, "--set", "neatq.generations=1"]) == 0
    assert cli.main(["train", "--resume", str(out), "--force", "--quiet",
                     "--no-report", "--set", "neatq.generations=2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "gymnax:CartPole-v1" and summary["generations_run"] >= 1
    saved = C.read_toml(out / "config.toml")
    assert saved["observation"]["low"] == [-2.4, -3.0, -0.21, -3.0]
    capsys.readouterr()
    assert cli.main(["evaluate", str(out), "--perturb", "5"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["perturbed"]["episodes"] == 5
    assert result["greedy"]["success"] == (result["greedy"]["return"] >= 500)
    # Gym's names label the episode and the network (gymnax has none).
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == ("t,cart x,cart velocity,pole angle,pole angular velocity,"
                      "action,reward"), header
    network = json.loads((out / "solution.json").read_text())
    assert network["actions"] == ["push left", "push right"], network["actions"]
    assert network["inputs"][0] == "cart x", network["inputs"]

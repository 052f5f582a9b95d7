"""The runnable examples in examples/ run (the user-task example is trained in
tests/experiments/test_neatq_program.py)."""

import importlib.util
import json
from pathlib import Path

import jax
import numpy as np
import pytest
from _shared_runs import shared_run

from neatq_jax import genome as G

ROOT = Path(__file__).resolve().parents[1]


def _module(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}",
                                                  ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ask_tell_example_evolves_on_its_own_fitness(capsys):
    example = _module("ask_tell")
    # The XOR smoke config's sizes: NEAT's programs are shared with its tests.
    example.PARAMS = G.NeatParams(n_inputs=2, n_outputs=1, pop_size=40, n_max=8,
                                  c_max=16, s_max=8)
    first = float(example.fitness(G.ask(G.init(jax.random.key(0),
                                                example.PARAMS))).max())
    best = example.main(generations=3)
    assert 0.0 < first <= best <= 64.0
    assert "generation 3: best" in capsys.readouterr().out


@pytest.mark.parametrize("task", ["pendulum", "walker"])
def test_play_example_replays_the_runs_greedy_episode_in_a_plain_loop(
        tmp_path_factory, task):
    run = shared_run(tmp_path_factory, task)  # both start from their fixed start
    summary = json.loads((run / "summary.json").read_text())
    played = _module("play").play(str(run))
    # The summary's `alone` episode is the plain loop's (one episode, one lane).
    # The batched `greedy` one rounds otherwise: the pendulum's still agrees, the
    # walker's return does not (-0.34274 against the loop's -0.34259 here).
    for episode in ("alone", "greedy") if task == "pendulum" else ("alone",):
        assert played["steps"] == summary[episode]["env_steps"], episode
        assert played["success"] == summary[episode]["success"], episode
        np.testing.assert_allclose(played["return"], summary[episode]["return"],
                                   rtol=1e-5, err_msg=episode)

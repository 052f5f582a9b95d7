"""NaN and inf at run level, through a user task (state, reward) and through
the weights: such an episode ends with return 0 and is counted in
``nan_episodes``, and no non-finite weight reaches a genome, a checkpoint or
``solution.json``. Lamarckian write-back clips to ±``neat.weight_cap``.

(The engine-level tests of the same are in tests/neatq/test_engine.py.)"""

import json

import jax
import numpy as np
import orbax.checkpoint as ocp

from faults._common import BIG_STEPS, assert_clean, neatq, records, summary
from neatq_jax import experiments
from neatq_jax import genome as G
from neatq_jax.rundir import RunDir, checkpoint_steps

CAP = 8.0  # NeatParams.weight_cap, the toy config's


def _saved_states(run):
    """(step, {path: array}) of every checkpoint's state, read without a template."""
    for step in checkpoint_steps(run):
        state = ocp.StandardCheckpointer().restore(run / "checkpoints" / str(step)
                                                   / "state")
        leaves = jax.tree_util.tree_leaves_with_path(state)
        yield step, {".".join(str(getattr(k, "key", k)) for k in path): np.asarray(x)
                     for path, x in leaves}


def assert_nothing_nonfinite_saved(run):
    """Every float in every checkpoint and every weight in solution.json is
    finite (but the best score before generation 1, which is −inf by design)."""
    for step, leaves in _saved_states(run):
        for name, x in leaves.items():
            if x.dtype.kind == "f" and not (step == 0 and name == "best.score"):
                assert np.isfinite(x).all(), (step, name)
    genes = json.loads((run / "solution.json").read_text())["genes"]
    weights = [g["weight"] for g in genes]  # NaN would be written as null
    assert all(isinstance(w, float) and np.isfinite(w) for w in weights), weights


def test_poisoned_states_and_rewards_end_episodes_and_are_counted(toy_run):
    done = summary(toy_run)
    assert 0 < done["nan_episodes"] < done["episodes"], done
    assert sum(r["nan_episodes"] for r in records(toy_run)) == done["nan_episodes"]
    assert_nothing_nonfinite_saved(toy_run)


def test_lamarckian_write_back_is_capped_at_the_weight_cap(monkeypatch, toy_config,
                                                          toy_run):
    """The genomes NEAT reproduces from (what ``tell`` gets) are clipped to ±8,
    as mutation clips, though the learned weights passed ±8 (the best network
    keeps them exactly); so are the saved genomes."""
    cfg, exp = experiments.load(toy_config, list(BIG_STEPS[1::2]))
    program = exp.program(cfg, RunDir(toy_run))
    parents = {}

    def tell(state, fitness, key, params):
        parents["weights"] = np.asarray(state.population.conn_weight)
        return real_tell(state, fitness, key, params)

    real_tell = G.tell
    monkeypatch.setattr(G, "tell", tell)
    state, _ = program.run_step(program.initial_state(), 1)
    assert np.abs(parents["weights"]).max() <= CAP
    assert np.abs(np.asarray(state["best"]["genome"].conn_weight)).max() > CAP
    _, last = list(_saved_states(toy_run))[-1]
    assert np.abs(last["neat.population.conn_weight"]).max() <= CAP


def test_overflowing_weights_end_every_episode_and_are_never_saved(
        tmp_path, capfd, toy_config, toy_run):
    run = tmp_path / "run"
    assert_clean(neatq(capfd, "train", toy_config, "--out", run, "--quiet",
                       "--set", "neatq.learning_rate=1e38"))
    done = summary(run)
    assert done["nan_episodes"] == done["episodes"] > 0, done
    assert_nothing_nonfinite_saved(run)

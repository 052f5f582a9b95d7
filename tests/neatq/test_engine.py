"""The NEAT+Q engine (neatq_jax.neatq.engine): whole generations, on the pendulum
and on the toy tasks of tests/_tasks.py."""

import subprocess
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _env import env_with_host_devices
from _listing import listing_ie
from _tasks import Bandit, Coin, Lottery, Params, Poisoned, biased_population

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.tasks import base
from neatq_jax.tasks import pendulum as P

HELPER = Path(__file__).with_name("_sharded_generation.py")
PEND = P.PendulumTask(P.make_params(variant="neatq", episode_seconds=2.0))
PEND_NEAT = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=8, n_max=10, c_max=24)
TOY_NEAT = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=6, n_max=8, c_max=12)
# One program per (task, spec, cfg, neat): the tests below share them.
RUN = jax.jit(NQ.run_generation, static_argnums=(3, 5, 6, 7))


def generation(cfg, task=PEND, neat=PEND_NEAT, pop=None, seed=0, **hyper):
    """One generation of ``cfg`` on ``task``; returns (population, result)."""
    if pop is None:
        pop = G.init(jax.random.key(seed), neat).population
    spec = base.episode_spec(task, task.default_params)
    res = RUN(pop, jax.random.key(seed + 1), NQ.hyper(**hyper), task,
              task.default_params, spec, cfg, neat)
    return pop, res


def test_uniform_gives_every_individual_its_budget():
    _, res = generation(NQ.EngineConfig(selection="uniform", episodes_per_individual=3))
    np.testing.assert_array_equal(np.asarray(res.episodes), 3)
    assert int(res.counts.episodes) == 8 * 3 and int(res.counts.nan_episodes) == 0
    assert int(res.counts.longest) == PEND.params.max_steps  # nobody falls over


def test_interval_estimation_favours_high_upper_bounds():
    cfg = NQ.EngineConfig(lanes=2, episodes_per_individual=6)
    neat = PEND_NEAT.replace(pop_size=12)
    _, res = generation(cfg, neat=neat)
    episodes = np.asarray(res.episodes)
    assert episodes.sum() == 12 * 6 and episodes.min() >= 1
    # Every individual got its first pass; the extra episodes went to the best.
    mean = np.asarray(res.mean_return)
    top = episodes > 1
    assert top.any() and not top.all()
    assert mean[top].mean() > mean[~top].mean()
    assert episodes.max() > 6


@pytest.mark.parametrize("seed_formula", [False, True], ids=["default", "quirk"])
def test_one_lane_generation_plays_the_listings_ie(seed_formula):
    # Fixed returns per individual (ε = 0, no learning): the engine's episode
    # counts are the sequential listing's, with either IE formula.
    cfg = NQ.EngineConfig(lanes=1, episodes_per_individual=5,
                          ie_seed_formula=seed_formula)
    task = Bandit()
    pop = G.init(jax.random.key(7), TOY_NEAT).population
    _, res = generation(cfg, task, TOY_NEAT, pop, epsilon=0.0, learning_rate=1e-30)
    returns = np.asarray(res.mean_return, np.float64)
    assert len(set(returns.round(6))) > 1  # not every network takes one action
    order = listing_ie(returns, 6 * 5, seed_formula)
    np.testing.assert_array_equal(res.episodes, np.bincount(order, minlength=6))


def test_groups_select_within_themselves():
    # Two IE groups of 6: each spends exactly its own budget on its own members.
    cfg = NQ.EngineConfig(lanes=4, episodes_per_individual=5, groups=2)
    _, res = generation(cfg, neat=PEND_NEAT.replace(pop_size=12))
    episodes = np.asarray(res.episodes).reshape(2, 6)
    np.testing.assert_array_equal(episodes.sum(1), [30, 30])
    assert episodes.min() >= 1 and episodes.max() > 5
    assert int(res.counts.episodes) == 60
    chex.assert_shape(res.weights, (12, 10, 10))


@pytest.mark.parametrize(
    "pop, lanes, groups, message",
    [(12, 4, 5, "not a multiple of groups 5"), (12, 3, 2, "3 lanes cannot be split"),
     (12, 4, 0, "at least 1")],
)
def test_bad_groups_are_refused(pop, lanes, groups, message):
    with pytest.raises(ValueError, match=message):
        NQ.EngineConfig(lanes=lanes, groups=groups).check_groups(pop)


def test_two_devices_equal_one(tmp_path):
    out = {}
    for n in (1, 2):
        env = env_with_host_devices(n)
        path = tmp_path / f"dev{n}.npz"
        subprocess.run([sys.executable, str(HELPER), str(path)], env=env, check=True,
                       timeout=300, capture_output=True)
        out[n] = np.load(path)
    assert int(out[1]["devices"]) == 1 and int(out[2]["devices"]) == 2
    assert int(out[1]["mesh_devices"]) == 0 and int(out[2]["mesh_devices"]) == 2
    # A group that finishes early must not wait in a collective for the others.
    assert int(out[2]["collectives"]) == 0
    assert int(out[1]["episodes"].sum()) == 8 * 3
    for field in out[1].files:
        if field not in ("devices", "mesh_devices"):
            np.testing.assert_array_equal(out[1][field], out[2][field], err_msg=field)


def test_darwinian_keeps_the_evolved_weights_and_lamarckian_writes_learning():
    cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=3)
    pop, res = generation(cfg)
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    learned = np.asarray(res.weights)
    assert not np.allclose(learned, w0)  # TD learning changed the weights
    lam = NQ.inherit(pop, res.weights, True)
    np.testing.assert_allclose(np.asarray(jax.vmap(G.dense_weights)(lam)), learned,
                               rtol=1e-6)
    dar = NQ.inherit(pop, res.weights, False)
    np.testing.assert_array_equal(np.asarray(dar.conn_weight),
                                  np.asarray(pop.conn_weight))


def test_credit_greedy_action_quirk_credits_the_greedy_output_only():
    # Bias → output 0 dominates, so the greedy action is always 0; exploring
    # takes the others. The quirk credits action 0 every step, so only output
    # 0's incoming weights learn; by default the explored outputs learn too.
    pop = biased_population(TOY_NEAT, [3.0, -3.0, -3.0])
    task = Bandit()
    cols = {}
    for quirk in (False, True):
        cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=4,
                              credit_greedy_action=quirk)
        _, res = generation(cfg, task, TOY_NEAT, pop, epsilon=0.5, learning_rate=0.5)
        change = np.abs(np.asarray(res.weights) - np.asarray(
            jax.vmap(G.dense_weights)(pop)))
        cols[quirk] = change[:, :, 3:6].max(axis=(0, 1))  # per output 0, 1, 2
    assert cols[False][0] > 0 and cols[False][1:].min() > 0
    assert cols[True][0] > 0 and cols[True][1:].max() == 0


def test_no_terminal_update_quirk_skips_every_update_of_one_step_episodes():
    task = Bandit()
    pop = G.init(jax.random.key(2), TOY_NEAT).population
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    for quirk in (False, True):
        cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=3,
                              no_terminal_update=quirk)
        _, res = generation(cfg, task, TOY_NEAT, pop, learning_rate=0.5)
        moved = np.abs(np.asarray(res.weights) - w0).max()
        assert (moved == 0.0) if quirk else (moved > 0.0)


def test_fitness_last_episode_quirk_scores_the_last_return():
    task = Lottery()  # each episode's return is drawn at reset
    for quirk in (False, True):
        cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=4,
                              fitness_last_episode=quirk)
        _, res = generation(cfg, task, TOY_NEAT)
        same = np.isclose(np.asarray(res.fitness), np.asarray(res.mean_return))
        assert same.all() != quirk
        assert np.all((np.asarray(res.fitness) >= 0) & (np.asarray(res.fitness) < 1))


def test_autodiff_generation_learns_as_the_seed_rule_without_hidden_nodes():
    learned = {}
    for rule in ("seed", "autodiff"):
        cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=3,
                              td_update=rule, autodiff_iters=8)
        pop, res = generation(cfg, Lottery(), TOY_NEAT, epsilon=0.3,
                              learning_rate=0.5)
        learned[rule] = np.asarray(res.weights)
        assert np.isfinite(learned[rule]).all() and int(res.counts.nan_episodes) == 0
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    assert np.abs(learned["seed"] - w0).max() > 1e-3
    np.testing.assert_allclose(learned["autodiff"], learned["seed"], atol=1e-5)


def test_td_off_plays_the_generation_of_alpha_zero_without_learning():
    # α = 0 makes every seed-rule step w + 0; the off rule leaves the step out.
    # The two programs fuse differently, so returns may differ in the last bit.
    cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=3)
    pop, alpha_zero = generation(cfg, alpha0=0.0)
    _, off = generation(NQ.EngineConfig(selection="uniform", episodes_per_individual=3,
                                        td_update="off"))
    _, learning = generation(cfg)
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    np.testing.assert_array_equal(np.asarray(off.weights), w0)
    np.testing.assert_array_equal(np.asarray(alpha_zero.weights), w0)
    chex.assert_trees_all_equal(off.episodes, alpha_zero.episodes)
    chex.assert_trees_all_equal(off.counts.env_steps, alpha_zero.counts.env_steps)
    chex.assert_trees_all_close(off.fitness, alpha_zero.fitness, rtol=1e-6)
    assert not np.array_equal(np.asarray(learning.weights), w0)


def test_eligibility_traces_start_at_zero_each_episode_and_act_within_one():
    """With one-step episodes a trace never outlives its first transition, so
    λ = 0.9 learns as the seed rule; on the pendulum's long episodes it does not."""
    learned = {}
    for task, neat in ((Lottery(), TOY_NEAT), (PEND, PEND_NEAT)):
        for decay in (0.0, 0.9):
            cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=3,
                                  trace_decay=decay)
            pop, res = generation(cfg, task, neat, epsilon=0.3, learning_rate=0.5)
            learned[type(task).__name__, decay] = np.asarray(res.weights)
            assert np.isfinite(learned[type(task).__name__, decay]).all()
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    np.testing.assert_allclose(learned["Lottery", 0.9], learned["Lottery", 0.0],
                               rtol=1e-5, atol=1e-6)
    assert np.abs(learned["PendulumTask", 0.0] - w0).max() > 1e-3
    assert np.abs(learned["PendulumTask", 0.9] - learned["PendulumTask", 0.0]
                  ).max() > 1e-3


@pytest.mark.parametrize("poison", ["obs", "reward", "weights"])
def test_nonfinite_episodes_score_zero_are_counted_and_never_reach_weights(poison):
    # About half the episodes (reset draw < 0.5) turn NaN/inf at step 2; for
    # "weights" a huge learning rate overflows every network's weights.
    task = Poisoned(Params(max_steps_in_episode=4, poison=poison, at=2))
    cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=4)
    rate = 1e38 if poison == "weights" else 0.002
    _, res = generation(cfg, task, TOY_NEAT, learning_rate=rate)
    nans = int(res.counts.nan_episodes)
    assert (nans == 24) if poison == "weights" else (3 < nans < 21), nans
    assert np.isfinite(np.asarray(res.weights)).all()
    assert np.isfinite(np.asarray(res.fitness)).all()
    # A clean episode earns 0.1 per step; a poisoned one scores 0.
    assert float(np.max(res.mean_return)) <= 0.4 + 1e-6
    if poison != "weights":
        assert float(np.min(res.mean_return)) < 0.4 - 1e-6


def test_online_success_stops_the_generation_and_greedy_mode_plays_on():
    # Coin: exploring episodes succeed now and then, but every network's greedy
    # action is 0, which never wins.
    pop = biased_population(TOY_NEAT, [3.0, -3.0, -3.0])
    for test in ("online", "greedy"):
        cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=20,
                              success=test)
        _, res = generation(cfg, Coin(), TOY_NEAT, pop, epsilon=0.5,
                            learning_rate=1e-30)
        assert bool(res.solution.found)
        played = int(res.counts.episodes)
        assert (played < 6 * 20) if test == "online" else (played == 6 * 20)
        if test == "online":
            assert 0 <= int(res.solution.individual) < 6


@pytest.mark.parametrize("mode", ["clip", "shift", "rank"])
def test_fitness_shaping_is_non_negative_and_keeps_the_order(mode):
    score = jnp.asarray([-3.0, 0.5, -1.0, 2.0], jnp.float32)
    played = jnp.asarray([1, 1, 1, 1], jnp.int32)
    fit = np.asarray(NQ.shape_fitness(score, played, mode))
    assert (fit >= 0).all()
    if mode == "clip":
        np.testing.assert_array_equal(fit, [0.0, 0.5, 0.0, 2.0])
    else:
        assert list(np.argsort(fit)) == [0, 2, 1, 3]


def test_output_offset_learns_negative_returns_as_the_thesis_rule_learns_shifted_ones():
    """Q = c · y + b: on one-step (terminal) episodes the target in output units is
    (r − b) / c, so rewards r with offset b learn exactly what rewards r − b learn
    without it. Without the offset, negative rewards lie below every output the
    sigmoid can give, and each update only pushes the credited output down."""
    cfg = NQ.EngineConfig(selection="uniform", episodes_per_individual=4,
                          output_scale=1.0)
    shifted = NQ.EngineConfig(selection="uniform", episodes_per_individual=4,
                              output_scale=1.0, output_offset=-1.0)
    negative = Bandit(Params(rewards=(-0.8, -0.45, -0.2)))
    pop = G.init(jax.random.key(3), TOY_NEAT).population
    w0 = np.asarray(jax.vmap(G.dense_weights)(pop))
    hyper = dict(epsilon=0.5, learning_rate=0.5)
    _, thesis = generation(cfg, Bandit(), TOY_NEAT, pop, **hyper)  # r = 0.2 … 0.8
    _, offset = generation(shifted, negative, TOY_NEAT, pop, **hyper)
    _, clipped = generation(cfg, negative, TOY_NEAT, pop, **hyper)
    chex.assert_trees_all_close(offset.weights, thesis.weights, rtol=1e-6, atol=1e-7)
    chex.assert_trees_all_equal(offset.episodes, thesis.episodes)
    np.testing.assert_allclose(np.asarray(offset.mean_return),
                               np.asarray(thesis.mean_return) - 1.0, atol=1e-6)
    # The links from the bias (slot 2, always 1) into the outputs (slots 3-5):
    # without the offset every update lowers them.
    bias = TOY_NEAT.n_inputs
    moved = np.asarray(clipped.weights)[:, bias, 3:6] - w0[:, bias, 3:6]
    assert moved.max() <= 0.0 and moved.min() < 0.0
    assert (np.asarray(offset.weights)[:, bias, 3:6] - w0[:, bias, 3:6]).max() > 0.0


def test_networks_that_never_settle_are_counted_where_they_run_the_cap():
    # bias → output 0 (weight 12) and output 0 → itself (−20): the synchronous
    # relaxation flips that output between about 1 and 0 and runs its whole cap
    # (3 × genes sweeps) on every step; without the loop it settles at once.
    cfg = NQ.EngineConfig(lanes=1, episodes_per_individual=5)  # the listing test's
    bias, out0 = TOY_NEAT.n_inputs, TOY_NEAT.n_inputs + 1
    settles = [(0, bias, out0, 12.0, True)]
    flips = [*settles, (1, out0, out0, -20.0, True)]
    counted = {}
    for name, genes in (("settles", settles), ("flips", flips)):
        pop = G.stack([G.make_genome(TOY_NEAT, [], genes)] * TOY_NEAT.pop_size)
        _, res = generation(cfg, Bandit(), TOY_NEAT, pop, epsilon=0.0,
                            learning_rate=1e-30)
        counted[name] = (int(res.counts.capped), int(res.counts.env_steps))
    assert counted["settles"][0] == 0
    assert counted["flips"][0] == counted["flips"][1] > 0  # every step it acted

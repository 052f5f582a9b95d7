"""The NEAT+Q training program (neatq_jax.experiments.neatq_program): generations
without recompiling, random bits hashed without loops, few programs in a fresh
process, Darwinian inheritance, and the greedy success test."""

import importlib
import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared_runs import RUNS, shared_run
from _tasks import biased_population

from neatq_jax import cli, experiments
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.experiments import artefacts, neatq_program
from neatq_jax.rundir import RunDir

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke_pendulum_neatq.toml"


class CompileCounter:
    """Counts XLA backend compiles while active, and programs loaded from the
    persistent compilation cache instead (the tests keep one)."""

    def __init__(self):
        self.count, self.on = 0, False
        jax.monitoring.register_event_duration_secs_listener(self._duration)
        jax.monitoring.register_event_listener(self._event)

    def _duration(self, name, _seconds, **_):
        self._event(name)

    def _event(self, name, **_):
        if self.on and name in ("/jax/core/compile/backend_compile_duration",
                                "/jax/compilation_cache/cache_hits"):
            self.count += 1

    def __enter__(self):
        self.count, self.on = 0, True
        return self

    def __exit__(self, *exc):
        self.on = False


COUNTER = CompileCounter()


def _program(tmp_path, name, sets):
    cfg, exp = experiments.load(SMOKE, sets)
    return exp.program(cfg, RunDir.create(tmp_path / name))


def test_generations_and_traced_constants_never_recompile(tmp_path):
    first = _program(tmp_path, "a", ["neatq.episodes_per_individual=2"])
    state = first.initial_state()
    state, _ = first.run_step(state, 1)  # compiles everything once
    with COUNTER as gens:
        for gen in (2, 3):
            state, record = first.run_step(state, gen)
    assert gens.count == 0, gens.count
    assert record["generation"] == 3 and int(state["neat"].generation) == 3
    # Another run that only changes traced constants reuses every program.
    other = _program(tmp_path, "b", [
        "neatq.episodes_per_individual=2", "neatq.epsilon=0.2", "neatq.gamma=0.5",
        "neatq.learning_rate=0.01", "neatq.alpha0=0.5", "neatq.ie_z=2.0"])
    assert other.hp != first.hp and other.engine == first.engine
    with COUNTER as again:
        state = other.initial_state()
        for gen in (1, 2, 3):
            state, _ = other.run_step(state, gen)
    assert again.count == 0, again.count


def _generation_hlo(tmp_path):
    """A smoke program and its compiled generation program's optimised HLO (one
    compile per process: ``compiled_groups`` keeps it)."""
    program = _program(tmp_path, "loops", ["neatq.episodes_per_individual=2"])
    program.initial_state()  # sets the generation program's arguments
    return program, neatq_program.compiled_groups(program._args0).as_text()


def test_the_generation_program_hashes_random_bits_without_loops(tmp_path):
    """The generation program lowers JAX's Threefry unrolled (neatq_jax._threefry):
    none of its while loops is a random draw's (JAX's CPU lowering makes one per
    draw, named after the draw's function)."""
    _, hlo = _generation_hlo(tmp_path)
    loops = re.findall(r' while\(.*op_name="([^"]*)"', hlo)
    assert loops  # the generation's own loops
    drawn = [name for name in loops
             if re.search(r"jit\((_threefry\w*|_uniform)\)[^()]*/while$", name)]
    assert not drawn, drawn


def test_the_step_loop_never_copies_the_lanes_weights(tmp_path):
    """No loop of the generation program copies the lanes' weights ``[L, N, N]``:
    the first successful lane is recorded after the switch, so the switch's
    conditional may update them in place (recorded before it, both of its
    branches copied them every step)."""
    program, hlo = _generation_hlo(tmp_path)
    lanes = program.engine.num_lanes(program.neat.pop_size) // program.engine.groups
    n = program.neat.n_max
    body = hlo.split("\nENTRY ")[0]  # the entry's own copies run once a generation
    weights = re.findall(rf"= f32\[{lanes},{n},{n}\]\S* copy\(", body)
    assert f"f32[{lanes},{n},{n}]" in body  # the lanes' weights are in the loop
    assert not weights, weights


def test_neat_tell_compiles_before_generation_one_and_only_once(tmp_path):
    """``initial_state`` compiles NEAT's ``tell`` (the generation program compiles
    meanwhile on a background thread), and generation 1's ``tell`` reuses it: its
    arguments match, committed fitness included (an uncommitted one compiles
    again). A population size no other test uses keeps the cache cold."""
    tell = importlib.import_module("neatq_jax.genome.evolve")._tell
    program = _program(tmp_path, "tell", ["neatq.episodes_per_individual=1",
                                          "neat.pop_size=23"])
    before = tell._cache_size()
    state = program.initial_state()
    assert tell._cache_size() == before + 1
    assert isinstance(program._compiled, neatq_program.InBackground)
    program.run_step(state, 1)
    assert tell._cache_size() == before + 1


def test_a_background_compile_reraises_its_error_in_the_caller():
    job = neatq_program.InBackground(lambda x: 1 // x, 0)
    with pytest.raises(ZeroDivisionError):
        job.result()
    assert neatq_program.InBackground(lambda x: x + 1, 2).result() == 3


COUNT_PROGRAMS = """
import sys, jax
from neatq_jax import cli
seen = []  # one event per program, compiled or loaded from the cache
jax.monitoring.register_event_duration_secs_listener(lambda name, _s, **_:
    seen.append(name) if name == "/jax/core/compile/backend_compile_duration" else None)
assert cli.main(sys.argv[1:]) == 0
print(len(seen))
"""


def test_a_fresh_process_compiles_few_programs(tmp_path):
    """A whole smoke run, evaluation included, in a fresh process: the programs
    compiled or loaded from the (session's) compilation cache. Each eager
    operation on a new shape is a program of its own (about 0.05 s of
    compiling); op by op, the trainer's bookkeeping and the final evaluation
    took 62 programs, now 27."""
    done = subprocess.run(
        [sys.executable, "-c", COUNT_PROGRAMS, "train", *RUNS["pendulum"], "--out",
         str(tmp_path / "run"), "--quiet", "--no-report"],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.split()[-1]) <= 32, done.stdout


def test_darwinian_run_reproduces_from_the_weights_before_learning(tmp_path):
    # With crossover and every mutation off, children are exact copies of
    # parents: a Darwinian generation's children carry initial weights only,
    # a Lamarckian one's the learned ones.
    off = ["neat.p_crossover=0", "neat.p_mutate_weight=0", "neat.p_add_node=0",
           "neat.p_add_conn=0", "neat.p_reenable=0", "neatq.episodes_per_individual=2",
           "neatq.selection=uniform"]
    rows = {}
    for lamarckian in (False, True):
        prog = _program(tmp_path, f"lam{lamarckian}",
                        [*off, f"neatq.lamarckian={str(lamarckian).lower()}"])
        state = prog.initial_state()
        before = np.asarray(state["neat"].population.conn_weight)
        res, _ = prog._play(state["neat"].population, 1, state["obs_stats"])
        learned = np.asarray(NQ.apply_learned_weights(state["neat"].population,
                                                      res.weights).conn_weight)
        assert not np.allclose(learned, before)  # learning moved the weights
        state, _ = prog.run_step(state, 1)
        after = np.asarray(state["neat"].population.conn_weight)
        source = learned if lamarckian else before
        rows[lamarckian] = all(any(np.array_equal(c, p) for p in source) for c in after)
        other = before if lamarckian else learned
        assert not any(np.array_equal(after[0], p) for p in other)
    assert rows == {False: True, True: True}


def test_greedy_test_never_accepts_a_network_that_fails_frozen(tmp_path):
    # Every network's greedy action is 0, so the pendulum never swings up frozen.
    # The online test would accept an exploring episode; the greedy one must not.
    prog = _program(tmp_path, "greedy", ["neatq.success=greedy",
                                         "neatq.episodes_per_individual=2",
                                         "neatq.selection=uniform"])
    state = prog.initial_state()
    pop = biased_population(prog.neat, [3.0, -3.0, -3.0])
    state["neat"] = state["neat"]._replace(population=pop)
    state, record = prog.run_step(state, 1)
    assert not record["solved"] and record["greedy_passed"] == 0
    assert record["greedy_standard_passed"] == 0 and "greedy_alone_passed" not in record
    assert record["greedy_episodes"] == prog.neat.pop_size
    assert not prog.done(state)


def test_score_greedy_makes_the_frozen_return_neats_fitness(tmp_path):
    # pendulum_neatq selects on each learned network's frozen greedy return from
    # the standard start, not on its learning episodes' mean return.
    sets = ["neatq.success=greedy", "neatq.episodes_per_individual=2",
            "neatq.selection=uniform"]
    records = {}
    for score in ("learning", "greedy"):
        prog = _program(tmp_path, score, [*sets, f"neatq.score={score}"])
        _, records[score] = prog.run_step(prog.initial_state(), 1)
    greedy, learning = records["greedy"], records["learning"]
    assert greedy["greedy_best_return"] == learning["greedy_best_return"]
    assert greedy["best_score"] == pytest.approx(greedy["greedy_best_return"])
    assert greedy["best_fitness"] == pytest.approx(greedy["best_score"])
    assert learning["best_score"] != pytest.approx(learning["greedy_best_return"])
    assert greedy["mean_score"] != pytest.approx(learning["mean_score"])
    # Either way online_return is the learning episodes' mean return, each episode
    # counted once: with uniform selection, the learning score's population mean.
    assert greedy["online_return"] == pytest.approx(learning["online_return"])
    assert learning["online_return"] == pytest.approx(learning["mean_score"])


def test_online_return_counts_each_learning_episode_once():
    # Interval estimation plays individuals unequally: 1 episode returning 1, 3
    # returning 3 on average, and one individual that never played.
    chex.assert_trees_all_close(
        neatq_program.online_return(np.array([1.0, 3.0, 0.0]), np.array([1, 3, 0])),
        2.5)
    assert np.isnan(neatq_program.online_return(np.zeros(2), np.zeros(2, int)))
    # The run's: over the generations' records, weighted by their episodes; a
    # generation without the field (or without episodes) does not count.
    records = [{"online_return": -2.0, "episodes": 30},
               {"online_return": 4.0, "episodes": 10},
               {"online_return": None, "episodes": 5}, {"episodes": 7}]
    chex.assert_trees_all_close(artefacts.run_online_return(records), -0.5)
    assert artefacts.run_online_return(records[2:]) is None


def test_neats_reproduction_runs_on_the_side_device_as_on_the_default(tmp_path):
    # Dispatched to a core of its own, it runs beside the greedy test; the
    # program is the same, so the next population must be bit for bit the one
    # of tell on the default device.
    prog = _program(tmp_path, "side", ["neatq.lamarckian=true"])
    state = prog.initial_state()
    pop = state["neat"].population
    res, _ = prog._play(pop, 1, state["obs_stats"])
    side, _ = prog._reproduce(state["neat"], pop, res)
    learned = NQ.inherit(pop, res.weights, True, prog.neat.weight_cap)
    here, _ = G.tell(state["neat"]._replace(population=learned), res.fitness, None,
                     prog.neat)
    devices = {d for x in jax.tree.leaves(side) for d in x.devices()}
    assert devices == {jax.local_devices()[-1]}
    chex.assert_trees_all_equal(jax.device_get(side), jax.device_get(here))


def test_group_balance_is_the_groups_mean_over_their_slowest():
    # Two generations: groups of 100 and 50 loop steps × lanes, then 30 and 30.
    chex.assert_trees_all_close(artefacts.group_balance([[100, 50], [30, 30]]),
                                105 / 130)
    assert artefacts.group_balance([[7]]) == 1.0
    assert artefacts.group_balance([]) is None
    records = [{"group_lane_steps": [100, 50]}, {"group_lane_steps": [30, 30]}, {}]
    chex.assert_trees_all_close(artefacts.run_group_balance(records), 105 / 130)
    assert artefacts.run_group_balance(records[2:]) is None


def test_each_generation_records_its_groups_and_neats_time(tmp_path_factory):
    """A two-group run's metrics split the loop steps by group, as the summed
    utilisation counts them, and time NEAT's reproduction as a wall-time field."""
    run = shared_run(tmp_path_factory, "pendulum")
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    summary = json.loads((run / "summary.json").read_text())
    for r in records:
        steps = r["group_lane_steps"]
        assert len(steps) == 2 and min(steps) > 0
        chex.assert_trees_all_close(r["env_steps"] / sum(steps), r["lane_utilisation"])
        chex.assert_trees_all_close(r["group_balance"],
                                    artefacts.group_balance([steps]))
        assert r["neat_s"] > 0  # no generation solves: NEAT reproduces after each
    chex.assert_trees_all_close(summary["group_balance"],
                                artefacts.run_group_balance(records))
    assert "neat_s" in summary["wall_time_fields"]


def test_the_robust_test_plays_scaled_starts_and_compiles_once_per_size(tmp_path,
                                                                      capsys):
    # Networks passing the standard start get the perturbed starts; their count
    # varies by generation and is padded, so 3 and then 4 of them share a program.
    prog = _program(tmp_path, "robust", ["neatq.success=greedy",
                                         "neatq.greedy_perturbed=3",
                                         "neatq.greedy_perturbed_scale=0.001"])
    assert prog.setup.perturbed.start_noise == (0.1, 0.1)  # evaluate's stay
    chex.assert_trees_all_close(prog.robust_starts.start_noise, (1e-4, 1e-4))
    state = prog.initial_state()
    prog._compiled.result()  # the generation's background compile, not counted
    pop, stats = state["neat"].population, state["obs_stats"]
    res = SimpleNamespace(weights=neatq_program._dense(pop))
    key = jax.random.key(7)
    played = []
    test = prog._frozen_test
    prog._frozen_test = lambda *args: played.append(args[4]) or test(*args)
    three = prog._robust_rates(pop, res, np.array([0, 1, 2]), 3, key, stats)
    with COUNTER as compiles:
        four = prog._robust_rates(pop, res, np.array([0, 1, 2, 5]), 3, key, stats)
    assert compiles.count == 0
    assert played == [prog.robust_starts] * 2
    chex.assert_trees_all_equal(four[0][:3], three[0])
    assert (three[1]["episodes"], four[1]["episodes"]) == (9, 12)
    alone = test(pop.node_kind[:3], neatq_program._iters(pop)[:3], res.weights[:3],
                 neatq_program.candidate_keys(key, 3), prog.robust_starts, stats)
    assert three[1]["env_steps"] == alone["env_steps"]  # the padding is not counted
    # A user task without start_noise cannot scale it: one line, nothing written.
    cfg = tmp_path / "coin.toml"
    cfg.write_text('task = "_tasks:Coin"\n[neatq]\ngreedy_perturbed_scale = 0.5\n')
    out = tmp_path / "run"
    assert cli.main(["train", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no start_noise to scale" in err, err
    assert not out.exists()


def _greedy_program(tmp_path, name, sets):
    """A greedy-criterion smoke program with ``sets``, its initial population and
    the population's size."""
    prog = _program(tmp_path, name, ["neatq.success=greedy", *sets])
    return prog, G.init(prog.k_init, prog.neat).population, prog.neat.pop_size


def test_the_confirmation_replays_only_the_networks_that_pass_and_must_pass_too(
        tmp_path):
    # Standard starts: networks 0-3 pass. The perturbed test (3 starts, rate 0.6)
    # keeps 0, 1, 3; the confirmation (5 fresh starts, the same rate) keeps 1, 3.
    prog, pop, n = _greedy_program(tmp_path, "confirm", [
        "neatq.greedy_perturbed=3", "neatq.greedy_perturbed_rate=0.6",
        "neatq.greedy_confirm=5"])
    rates = {3: {0: 1.0, 1: 2 / 3, 2: 1 / 3, 3: 1.0}, 5: {0: 0.4, 1: 0.8, 3: 0.6}}
    calls = []

    def standard(*args):
        success = np.zeros((n, 1), bool)
        success[:4] = True
        return {"success": success, "returns": np.zeros((n, 1)), "env_steps": n,
                "episodes": n}

    def robust(_pop, _res, idx, episodes, key, _stats):
        calls.append((idx.tolist(), episodes, jax.random.key_data(key).tolist()))
        return (np.array([rates[episodes][i] for i in idx]),
                {"env_steps": 7 * episodes * len(idx), "episodes": episodes * len(idx)})

    prog._frozen_test, prog._robust_rates = standard, robust
    test = prog._greedy_test(pop, SimpleNamespace(weights=None), 1, None)
    assert [c[:2] for c in calls] == [([0, 1, 2, 3], 3), ([0, 1, 3], 5)]
    assert calls[0][2] != calls[1][2]  # the confirmation's starts are fresh
    chex.assert_trees_all_equal(np.flatnonzero(test["passed"]), np.array([1, 3]))
    assert (test["robust_rate"], test["confirm_rate"]) == (1.0, 0.8)
    assert test["episodes"] == n + 4 * 3 + 3 * 5
    # Without a confirmation the perturbed test decides, as before.
    prog.confirm_episodes, calls[:] = 0, []
    test = prog._greedy_test(pop, SimpleNamespace(weights=None), 1, None)
    assert len(calls) == 1 and "confirm_rate" not in test
    chex.assert_trees_all_equal(np.flatnonzero(test["passed"]), np.array([0, 1, 3]))


def test_the_alone_stage_replays_each_passing_network_on_one_lane_and_must_pass(
        tmp_path):
    # Networks 0-3 pass the batched test from both standard starts. Played alone,
    # one episode a call, network 2 fails from the second start: so 0, 1 and 3
    # go on to the perturbed test, and only they may be saved.
    prog, pop, n = _greedy_program(tmp_path, "alone", [
        "neatq.greedy_episodes=2", "neatq.greedy_alone=true",
        "neatq.greedy_perturbed=3"])
    alone, robust_calls = [], []

    def frozen_test(kinds, iters, weights, keys, params, stats, frozen=None):
        if frozen is None:  # the batched test of every network
            success = np.zeros((n, 2), bool)
            success[:4] = True
            return {"success": success, "returns": np.zeros((n, 2)),
                    "env_steps": 10 * n, "episodes": 2 * n}
        assert frozen.lanes == 1 and weights.shape[0] == keys.shape[0] == 1
        ind = int(weights[0, 0, 0])
        alone.append((ind, jax.random.key_data(keys[0]).tolist()))
        won = not (ind == 2 and [i for i, _ in alone].count(2) == 2)
        return {"success": np.array([[won]]), "returns": np.zeros((1, 1)),
                "env_steps": 5, "episodes": 1}

    def robust(_pop, _res, idx, episodes, key, _stats):
        robust_calls.append(idx.tolist())
        return np.ones(len(idx)), {"env_steps": 0, "episodes": 0}

    prog._frozen_test, prog._robust_rates = frozen_test, robust
    weights = jnp.arange(n, dtype=jnp.float32).reshape(n, 1, 1)
    test = prog._greedy_test(pop, SimpleNamespace(weights=weights), 1, None)
    assert [i for i, _ in alone] == [0, 0, 1, 1, 2, 2, 3, 3]
    assert alone[0][1] != alone[1][1] and alone[0][1] == alone[2][1]  # both starts
    assert robust_calls == [[0, 1, 3]]
    chex.assert_trees_all_equal(np.flatnonzero(test["passed"]), np.array([0, 1, 3]))
    assert test["episodes"] == 2 * n + 8 and test["env_steps"] == 10 * n + 40
    assert test["walks"].sum() == 4 and test["alone_passed"] == 3  # in metrics.jsonl
    # Off (the default), the batched test decides alone.
    prog.alone, alone[:], robust_calls[:] = False, [], []
    test = prog._greedy_test(pop, SimpleNamespace(weights=weights), 1, None)
    assert not alone and robust_calls == [[0, 1, 2, 3]]
    assert "alone_passed" not in test


# The NEAT sizes of the smoke pendulum config: NEAT's programs are shared.
SMALL_NEAT = ["--set", "neat.pop_size=40", "--set", "neat.n_max=12", "--set",
              "neat.c_max=40"]


def test_greedy_solution_replays_to_success_with_evaluate(tmp_path, capsys):
    # Coin (tests/_tasks.py, loaded as a user task): a network succeeds frozen
    # if its greedy action is 1, so generation 1 solves.
    cfg = tmp_path / "coin.toml"
    cfg.write_text('task = "_tasks:Coin"\n[neatq]\ngenerations = 3\n'
                   'episodes_per_individual = 2\nselection = "uniform"\n')
    out = tmp_path / "run"
    assert cli.main(["train", str(cfg), "--out", str(out), "--quiet", "--no-report",
                     *SMALL_NEAT]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solved"] and summary["success_test"] == "greedy"
    assert summary["generation_solved"] == 1 and summary["greedy"]["success"]
    capsys.readouterr()
    assert cli.main(["evaluate", str(out), "--perturb", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["network"] == "solution" and result["greedy"]["success"]
    assert result["alone"] == summary["alone"] and result["alone"]["success"]
    assert result["perturbed"] == {**result["perturbed"], "episodes": 20,
                                   "success_rate": 1.0}
    # Coin's params carry no start_noise: nothing to scale.
    assert cli.main(["evaluate", str(out), "--perturb-scale", "0.5"]) == 2
    assert "no start_noise to scale" in capsys.readouterr().err
    # solution.json is the frozen controller: its greedy action is 1.
    neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=40, n_max=12, c_max=40)
    genome = G.genome_from_json(artefacts.read_network(RunDir(out)), neat)
    q = G.forward(genome, jnp.asarray([0.5, 0.0], jnp.float32), neat)
    assert int(jnp.argmax(q)) == 1


def test_evaluate_scales_the_perturbed_starts(tmp_path_factory, capsys):
    run = shared_run(tmp_path_factory, "pendulum")
    perturbed = {}
    for scale in ("1", "0.001"):
        capsys.readouterr()
        assert cli.main(["evaluate", str(run), "--perturb", "4",
                         "--perturb-scale", scale]) == 0
        perturbed[scale] = json.loads(capsys.readouterr().out)["perturbed"]
    assert perturbed["1"]["start_noise"] == [0.1, 0.1]
    chex.assert_trees_all_close(perturbed["0.001"]["start_noise"], [1e-4, 1e-4])
    # The episodes themselves start elsewhere, not only the label.
    assert perturbed["1"]["mean_return"] != perturbed["0.001"]["mean_return"]


def test_the_example_user_task_trains_resumes_and_evaluates(tmp_path, capsys,
                                                             monkeypatch):
    monkeypatch.chdir(ROOT)  # examples/ is imported from the current directory
    out = tmp_path / "dock"
    args = ["train", "examples/docking.toml", "--out", str(out), "--quiet",
            "--no-report", *SMALL_NEAT, "--set", "neatq.generations=2"]
    assert cli.main(args) == 0
    assert "output_offset" not in capsys.readouterr().err  # its Q covers the returns
    assert cli.main(["train", "--resume", str(out), "--force", "--quiet", "--no-report",
                     "--set", "neatq.generations=3"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert summary["generations_run"] == len(lines) == 3 or summary["solved"]
    assert summary["task"] == "examples.docking:docking"
    capsys.readouterr()
    assert cli.main(["evaluate", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["task"] == "examples.docking:docking"
    assert set(result) >= {"greedy", "exploring", "perturbed"}
    # The thesis' Q = c · outputs cannot reach the task's negative returns.
    assert cli.main(["train", "examples/docking.toml", "--out", str(tmp_path / "q0"),
                     "--quiet", "--no-report", *SMALL_NEAT, "--set",
                     "neatq.generations=1", "--set", "neatq.output_offset=0.0"]) == 0
    err = capsys.readouterr().err
    assert "warning: every learning episode of generation 1" in err
    assert len(err.strip().splitlines()) == 1


def test_a_neatq_run_counts_where_the_padded_sizes_bound(tmp_path_factory):
    """Every NEAT generation of a NEAT+Q run records the genomes forced into the
    closest species, and the summary totals them beside the config's sizes."""
    run = shared_run(tmp_path_factory, "pendulum")
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert all("species_overflow" in r for r in records if not r["solved"])
    summary = json.loads((run / "summary.json").read_text())
    cfg = experiments.load(str(run / "config.toml"), [], None)[0]
    sizes = {m: cfg["neat"][size] for m, size in G.CAPACITY_LIMITS.items()}
    assert {m: c["limit"] for m, c in summary["capacity"].items()} == sizes
    assert summary["capacity"]["species_overflow"]["count"] == sum(
        r.get("species_overflow", 0) for r in records)
    assert summary["capped_relaxations"] == sum(r["capped_relaxations"]
                                                for r in records)


def test_summary_notes_name_what_bound_a_run():
    quiet = {"capacity": G.capacity_summary([{}], G.NeatParams()),
             "capped_relaxations": 0}
    assert artefacts.summary_notes(quiet) == []
    loud = {"capacity": G.capacity_summary([{"skipped_add_node": 4}], G.NeatParams()),
            "capped_relaxations": 7}
    notes = artefacts.summary_notes(loud)
    assert len(notes) == 2 and all("\n" not in n for n in notes)
    assert "neat.n_max = 24 in 1 generation (4 add-node" in notes[0]
    assert notes[1].startswith("note: 7 forward passes ran the relaxation's whole cap")


def test_the_progress_line_names_capped_relaxations_only_when_there_were_some():
    record = {"solved": False, "best_fitness": 0.5, "longest_episode_steps": 300,
              "env_steps_per_s": 4e5, "capped_relaxations": 0}
    line = neatq_program.NeatQProgram.note(None, record)
    assert "capped" not in line and "0.40 M steps/s" in line
    line = neatq_program.NeatQProgram.note(None, {**record, "capped_relaxations": 12})
    assert line.endswith("0.40 M steps/s  12 capped relaxations")

"""benchmarks/vs_thesis.py at a tiny scale; the NumPy walker peer against the engine."""

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared_runs import shared_run

from neatq_jax import experiments, runlock
from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.genome import io as genome_io
from neatq_jax.genome import network as net
from neatq_jax.genome.layout import KIND_HIDDEN, KIND_OUTPUT
from neatq_jax.physics import walker as phys
from neatq_jax.tasks import walker as task

ROOT = Path(__file__).resolve().parents[1]
WORKLOAD_KEYS = {
    "label", "scaled", "scale_note", "thesis", "measured", "compile_s", "full_scale",
    "env_steps_per_s", "episodes_per_s", "generations_per_hour", "time_to_solution_s",
    "speedup_vs_thesis", "speedup_vs_thesis_excl_compile",
}  # fmt: skip


def _peer():
    """benchmarks/numpy_walker_peer.py, imported by path."""
    spec = importlib.util.spec_from_file_location(
        "neatq_bench_numpy_walker_peer", ROOT / "benchmarks" / "numpy_walker_peer.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


peer = _peer()


def _jax_rollout(state, actions, params):
    """``step_env`` over ``actions``: physics states, rewards, strikes, falls."""

    def body(s, a):
        _, s2, r, term, _, info = task.advance(s, a, params)
        return s2, (s2.physics, r, info["strike"], term)

    return jax.lax.scan(body, state, jnp.asarray(actions, jnp.int32))[1]


def _peer_rollout(s, actions):
    xs, rs, strikes, terms = [], [], [], []
    for a in actions:
        _, s, r, term, _, strike = peer.step(s, int(a))
        xs.append(s["x"])
        rs.append(r)
        strikes.append(strike)
        terms.append(term)
    return np.array(xs), np.array(rs), np.array(strikes), np.array(terms)


def _pre_strike():
    """Swing foot 2 mrad above the ground in front, retracting: strikes at once."""
    a = 0.2
    x = np.array([math.pi / 2 - a, 3 * math.pi / 2 + a + 2e-3, math.pi / 2 + 0.05,
                  -1.0, -1.5, 0.3, 40.0, -5.0])  # fmt: skip
    return x


@pytest.mark.parametrize("start", ["reset", "pre_strike"])
def test_numpy_peer_steps_like_jax_step_env(start):
    """Same action sequence, float64: the peer's states match ``advance`` to 1e-4."""
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 6, 300)
    with jax.enable_x64(True):
        params = task.make_params(dtype="float64")
        _, js = task.reset_state(jax.random.key(0), params)
        ps = peer.reset()
        if start == "pre_strike":
            x = _pre_strike()
            h = float(phys.foot_height(jnp.asarray(x), params.physics))
            js = js._replace(physics=jnp.asarray(x), prev_foot_height=jnp.asarray(h),
                             cos_theta1_prev=jnp.cos(jnp.asarray(x[0])))  # fmt: skip
            ps = {"x": x, "h_prev": h, "cos_prev": math.cos(x[0]), "step": 0}
        out = _jax_rollout(js, actions, params)
        jx, jr, jstrike, jterm = (np.asarray(v) for v in out)
    px, pr, pstrike, pterm = _peer_rollout(ps, actions)
    # All 300 steps, falls included: the walker keeps integrating after one.
    np.testing.assert_allclose(px, jx, atol=1e-4, rtol=0)
    np.testing.assert_allclose(pr, jr, atol=1e-6)
    np.testing.assert_array_equal(pstrike, jstrike)
    np.testing.assert_array_equal(pterm, jterm)
    if start == "pre_strike":
        assert jstrike[0]  # the impact branch was compared


def test_numpy_peer_forward_and_backprop_match_the_engine():
    """Peer relaxation and backprop rule = ``relax`` and ``seed_update`` (1 hidden)."""
    n, n_in = 24, peer.N_IN
    kind = np.zeros(n, np.int32)
    kind[:n_in], kind[n_in] = 1, 4
    kind[peer.OUT0 : peer.OUT0 + peer.N_OUT] = KIND_OUTPUT
    hidden = peer.OUT0 + peer.N_OUT
    kind[hidden] = KIND_HIDDEN
    rng = np.random.default_rng(0)
    w = np.zeros((n, n))
    w[: n_in + 1, peer.OUT0 : hidden] = rng.uniform(-2.5, 2.5, (n_in + 1, peer.N_OUT))
    w[0, hidden], w[hidden, peer.OUT0 + 2], w[hidden, hidden] = 0.7, -1.2, 0.3
    mask = w != 0
    x = rng.uniform(-1, 1, n_in)
    is_unit = (kind == KIND_OUTPUT) | (kind == KIND_HIDDEN)
    cap = 3 * int(mask.sum())
    y_peer = peer.relax(w, is_unit, x, cap)
    slot, delta = peer.OUT0 + 2, 0.37
    w_peer = peer.backprop(w, mask, y_peer, slot, delta, 1)
    with jax.enable_x64(True):
        y_jax = net.relax(jnp.asarray(w), jnp.asarray(kind), jnp.asarray(x), cap)[0]
        w_jax = NQ.seed_update(
            jnp.asarray(w)[None], jnp.asarray(mask)[None], y_jax[None],
            jnp.asarray([slot]), jnp.asarray([delta]), jnp.asarray([1], jnp.int32),
            peer.LR,
        )[0][0]  # fmt: skip
    np.testing.assert_allclose(y_peer, np.asarray(y_jax), atol=1e-12)
    np.testing.assert_allclose(w_peer, np.asarray(w_jax), atol=1e-12)
    assert not np.allclose(w_peer, w)  # the update did something


def test_numpy_peer_measures_throughput():
    r = peer.measure(0.2)
    assert r["env_steps"] > 0 and r["env_steps_per_s"] > 0


def test_bench_tiny_writes_the_results_schema(tmp_path):
    """``neatq bench --tiny``: every workload block, the machine, the peer ratios."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-m", "neatq_jax.cli", "bench", "--tiny", "--out",
         str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = tmp_path.glob("*-tiny.json")
    assert path.with_suffix(".md").is_file()
    res = json.loads(path.read_text())
    assert res["mode"] == "tiny" and res["scaled"] is True
    for key in ("cpu", "cpu_family", "simd", "cores", "ram_gib", "jax", "jaxlib",
                "devices", "load_average_start", "load_average_end"):  # fmt: skip
        assert key in res["machine"], key
    assert set(res["workloads"]) == {"tabular", "pendulum", "walker"}
    for name, w in res["workloads"].items():
        assert WORKLOAD_KEYS <= set(w), (name, WORKLOAD_KEYS - set(w))
        assert w["scaled"] and w["scale_note"].startswith("scaled: "), name
        assert w["compile_s"] > 0 and w["speedup_vs_thesis"] > 0, name
        assert set(w["time_to_solution_s"]) >= {"median", "min", "max", "n"}
    walker = res["workloads"]["walker"]
    assert len(walker["seeds"]) == 1 and "s_per_generation" in walker["seeds"][0]
    assert res["peers"]["numpy_walker"]["ratio"] > 0
    xor = res["peers"]["neat_python_xor"]
    assert xor["ours_s_per_generation"] > 0
    assert (xor["ratio"] is not None) == xor["available"]
    # Every printed line of a scaled workload says so.
    table = [ln for ln in proc.stdout.splitlines() if ln.startswith(("==", "  "))]
    assert table and all("[scaled: " in ln or "[shortened: " in ln for ln in table)


def test_bench_cli_help_and_one_line_errors():
    """``neatq bench --help`` is vs_thesis.py's; a bad flag: one error line, exit 2."""
    run = lambda *a: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "neatq_jax.cli", "bench", *a],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    helped = run("--help")
    assert helped.returncode == 0 and "usage: neatq bench" in helped.stdout
    assert "--quick" in helped.stdout
    for bad in (["--bogus"], ["--tabular-episodes", "70000"]):
        proc = run(*bad)
        assert proc.returncode == 2
        assert proc.stderr.strip().count("\n") == 0, proc.stderr
        assert proc.stderr.startswith("neatq bench: error: ")


def test_seeds_script_checks_every_variant_before_training(tmp_path):
    """A bad override in the last variant: one error line, exit 2, nothing written."""
    out = tmp_path / "seeds"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "seeds.py"),
         str(ROOT / "configs" / "smoke_pendulum_neatq.toml"), "--seeds", "0", "1",
         "--variant", "ok:", "--variant", "bad:pendulum.max_torque=100",
         "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert proc.stderr.startswith("seeds.py: error: pendulum.max_torque")
    assert proc.stdout == "" and not out.exists()


def test_seeds_script_fresh_trains_each_seed_in_its_own_cold_process(tmp_path):
    """--fresh: the run directory is neatq train's, and the row has its process time."""
    out = tmp_path / "seeds"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "seeds.py"), "smoke_pendulum_neatq",
         "--seeds", "3", "--fresh", "--column", "generations_run", "--paired",
         "online_return", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "default" / "seed3" / "summary.json").read_text())
    chex.assert_equal(summary["generations_run"], 2)
    assert (out / "default" / "seed3" / "config.toml").is_file()
    header, _, row = proc.stdout.splitlines()[:3]
    assert header == "| variant | seed | generations_run | process_s |"
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:3] == ["default", "3", "2"]
    # The whole process outlasts the training it reports, compile included.
    assert float(cells[3]) > summary["wall_time_s"] > summary["compile_time_s"] > 0
    (result,) = json.loads((out / "results.json").read_text())
    assert result["process_s"] == pytest.approx(float(cells[3]), rel=1e-2)
    # The comparison table: the smoke run does not solve, so no spread to give.
    table = (out / "comparison.md").read_text().splitlines()
    assert table[2] == "| default | 0 / 1 | - | - | - |"
    # --paired: the run's online return, alone (no second variant to pair with).
    assert table[4].startswith("| variant | online_return, mean ± std |")
    assert table[6] == f"| default | {summary['online_return']:.4g} ± 0 | - | - | - |"
    assert proc.stdout.rstrip().endswith(table[6])


@pytest.mark.parametrize(("table", "p"), [
    # SciPy's scipy.stats.fisher_exact (two-sided) on the same tables.
    ((8, 10, 6, 10), 0.6285), ((11, 20, 8, 20), 0.5273), ((11, 20, 5, 20), 0.1053),
    ((5, 5, 2, 5), 0.1667), ((6, 7, 4, 7), 0.5594), ((16, 30, 15, 30), 1.0),
    ((3, 3, 0, 3), 0.1), ((0, 10, 0, 10), 1.0),
])  # fmt: skip
def test_fisher_exact_gives_scipys_two_sided_p_values(table, p):
    stats = _bench_module("_stats")
    assert stats.fisher_exact(*table) == pytest.approx(p, abs=5e-5)
    # Swapping the variants, or solved with unsolved, tests the same table.
    a, n, b, m = table
    assert stats.fisher_exact(b, m, a, n) == pytest.approx(p, abs=5e-5)
    assert stats.fisher_exact(n - a, n, m - b, m) == pytest.approx(p, abs=5e-5)
    with pytest.raises(ValueError, match="between 0 and the runs"):
        stats.fisher_exact(4, 3, 0, 3)


@pytest.mark.parametrize(("differences", "p"), [
    # SciPy's scipy.stats.permutation_test (permutation_type="samples", the sum,
    # n_resamples=inf, two-sided) on the same differences.
    ([1, 2, 3, 4, 5, 6, 7, 8, 9, 10], 0.001953125), ([1, -2, 3], 0.75),
    ([0.5, 0.5], 0.5), ([3.7, -1.2, 2.5, 0.4, 1.9, -0.3, 2.2], 0.09375),
])  # fmt: skip
def test_sign_flip_gives_scipys_exact_paired_permutation_p_values(differences, p):
    stats = _bench_module("_stats")
    assert stats.sign_flip_p(differences) == pytest.approx(p, rel=1e-9)
    # The test is symmetric: the opposite differences are as extreme.
    assert stats.sign_flip_p([-d for d in differences]) == pytest.approx(p, rel=1e-9)
    with pytest.raises(ValueError, match="at most 20 pairs"):
        stats.sign_flip_p([1.0] * 21)


def test_the_paired_table_compares_each_variant_on_the_seeds_both_have():
    stats = _bench_module("_stats")
    off = stats.Paired("off", {0: -180.0, 1: -175.0, 2: -178.0})
    on = stats.Paired("on", {0: -176.0, 1: -177.0, 2: -170.0, 3: -150.0})
    header, _, first, second = stats.paired_table("online_return", [off, on])
    assert header.startswith("| variant | online_return, mean ± std | minus off")
    assert first == "| off | -177.7 ± 2.1 | - | - | - |"
    # Seed 3 has no partner: the mean covers it, the paired columns do not.
    assert second == "| on | -168.2 ± 11 | +3.333 | 2 / 1 of 3 | 0.5 |"


def test_the_comparison_table_gives_each_variants_solved_runs_and_their_spread():
    stats = _bench_module("_stats")
    on = stats.summarize("on", [
        {"solved": True, "generation_solved": g, "wall_time_s": t}
        for g, t in ((55, 68.8), (73, 86.1), (100, 124.7))
    ] + [{"solved": False, "generation_solved": None, "wall_time_s": 500.0}] * 2)
    off = stats.summarize("off", [{"solved": True, "generation_solved": 81,
                                   "wall_time_s": 165.0}]
                          + [{"solved": False, "wall_time_s": 510.0}] * 4)
    chex.assert_equal((on.solved, on.runs, on.generations), (3, 5, [55, 73, 100]))
    header, _, first, second = stats.comparison_table([on, off])
    assert header.endswith("| p vs on |")
    assert first == "| on | 3 / 5 | 73 (55–100) | 86.1 (68.8–125) | - |"
    assert second == "| off | 1 / 5 | 81 | 165 | 0.52 |"


def test_seeds_script_releases_each_run_directory_when_its_run_ends(tmp_path,
                                                                  monkeypatch):
    """A finished seed can be evaluated while later seeds still train."""
    seeds = _bench_module("seeds")
    cfg, exp = experiments.load(ROOT / "configs" / "smoke_pendulum_neatq.toml")
    held = []

    def fake_train(cfg, exp, run):
        held.append(runlock.holder(run.path)[1])
        return {"solved": False}

    monkeypatch.setattr(seeds, "train_config", fake_train)
    assert seeds.train_seed(tmp_path / "seed0", cfg, exp) == {"solved": False}
    assert held == ["WRITE"]  # locked while it trains
    assert runlock.holder(tmp_path / "seed0")[1] is None  # released (/proc/locks)


def test_pendulum_policies_reads_a_saved_linear_network_as_its_policy():
    policies = _bench_module("pendulum_policies")
    neat = G.NeatParams(n_inputs=2, n_outputs=3, n_max=8, c_max=12)
    nodes = [{"id": i, "kind": k} for i, k in enumerate((1, 1, 4, 2, 2, 2))]
    genes = [{"innovation": 3 * f + t, "from": f, "to": t, "weight": 10.0 * f + t,
              "enabled": f != 1 or t != 4} for f in range(3) for t in range(3, 6)]
    genome = genome_io.genome_from_json({"nodes": nodes, "genes": genes}, neat)
    w, b = policies.linear_weights(genome, neat)
    chex.assert_trees_all_equal(w, np.array([[3, 4, 5], [13, 0, 15]], np.float32))
    chex.assert_trees_all_equal(b, np.array([23, 24, 25], np.float32))
    hidden = {"nodes": [*nodes, {"id": 6, "kind": 3}], "genes": genes}
    with pytest.raises(SystemExit, match="hidden nodes"):
        policies.linear_weights(genome_io.genome_from_json(hidden, neat), neat)


def _bench_module(name: str):
    """benchmarks/NAME.py, imported by path."""
    spec = importlib.util.spec_from_file_location(
        f"neatq_bench{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _walker_profile():
    """benchmarks/_walker_profile.py as a module."""
    return _bench_module("_walker_profile")


def test_loop_ops_counts_the_outer_and_nested_loop_bodies():
    """The profile's operation count: more work in a body, more operations."""
    loop_ops = _walker_profile().loop_ops

    def compiled(body):
        # A traced trip count, so XLA keeps the loop (as the engine's while loop).
        fn = jax.jit(lambda x, n: jax.lax.fori_loop(0, n, lambda i, x: body(x), x))
        return fn.lower(jnp.ones((4, 4), jnp.float32), 5).compile().as_text()

    def nested(x):
        return jax.lax.while_loop(lambda y: jnp.sum(y) < 1e6, lambda y: y @ y + 1.0, x)

    small = loop_ops(compiled(lambda x: x * 2.0))
    big = loop_ops(compiled(lambda x: jnp.sort(jnp.sin(x) @ x, axis=0) @ x))
    inner = loop_ops(compiled(nested))
    assert small[0] >= 1 and small[1] == 0
    assert big[0] > small[0] and big[1] == 0
    assert inner[1] >= 1  # the inner while's body


def _cpu_profile():
    """benchmarks/_cpu_profile.py as a module."""
    return _bench_module("_cpu_profile")


def test_perf_report_is_split_into_components():
    """`perf report --sort dso` lines go to their component; headers are skipped."""
    report = "\n".join([
        "# Samples: 8K of event 'cpu-clock'",
        "#   Overhead  Shared Object",
        "    56.39%  [JIT] tid 13697",
        "    18.69%  libjax_common.so",
        "    11.01%  libm.so.6",
        "     5.64%  libc.so.6",
        "     0.72%  [kernel.kallsyms]",
        "",
    ])
    shares = _cpu_profile().parse_perf_dso(report)
    assert shares == {
        "XLA's compiled kernels": 56.39,
        "XLA's runtime (thunk dispatch, thread pool, TopK)": 18.69,
        "libm (sin, cos, called per element)": 11.01,
        "libc (memory copies, malloc)": 5.64,
        "other": 0.72,
    }


def test_compile_log_splits_one_programs_compile_into_passes_and_kernels():
    """Only the kernels between the program's code-generation start and end count,
    summed per thread and kernel (MLIR and LLVM); other programs' lines do not."""
    pre = "I1223 18:44:0"
    log = "\n".join([
        f"{pre}1.100000   11 ir_compiler.cc:293] Compiled LLVM module: "
        "__compute_module_other_kernel_module time: 9 ms (9000 us) (cumulative: x)",
        f"{pre}2.212370   71 cpu_compiler.cc:1269] Running HLO passes on "
        "[jit_run_groups] for CPU time: 610 ms (610039 us) (cumulative: 633 ms)",
        f"{pre}2.212521   71 cpu_compiler.cc:2091] Compiling: jit_run_groups",
        f"{pre}2.300000   77 fusion_compiler.cc:494] Compiled MLIR module: "
        "add_divide_fusion_kernel_module time: 7.5 ms (7500 us) (cumulative: x)",
        f"{pre}2.400000   77 ir_compiler.cc:293] Compiled LLVM module: "
        "__compute_module_add_divide_fusion_kernel_module time: 192.5 ms (x) (c)",
        f"{pre}2.500000   78 ir_compiler.cc:293] Compiled LLVM module: "
        "__compute_module_wrapped_gather_kernel_module time: 500 us (500 us) (c)",
        "noise that is not a log line",
        f"{pre}5.105959   71 cpu_compiler.cc:2094] Compiling [jit_run_groups] for "
        "CPU using JIT time: 2.89 s (2893433 us) (cumulative: 3.14 s)",
        f"{pre}5.200000   77 ir_compiler.cc:293] Compiled LLVM module: "
        "__compute_module_tell_kernel_module time: 50 ms (50000 us) (c)",
    ])
    found = _bench_module("_compile_log").parse(log)
    assert found["hlo_passes_s"] == pytest.approx(0.610)
    assert found["codegen_s"] == pytest.approx(5.105959 - 2.212521)
    assert found["kernels"] == 2
    assert found["threads"] == {"77": pytest.approx({"MLIR": 0.0075, "LLVM": 0.1925}),
                                "78": pytest.approx({"MLIR": 0.0, "LLVM": 0.0005})}
    assert [name for name, _ in found["top"]] == ["add_divide_fusion",
                                                  "wrapped_gather"]
    assert found["top"][0][1] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="jit_run_groups"):
        _bench_module("_compile_log").parse(log.split("Compiling: ")[0])


def test_kernel_table_counts_every_launch_of_a_loop_body(tmp_path):
    """A traced loop of 7 iterations: its body's kernel is counted 7 times, and
    exclusive times are never negative."""
    fn = jax.jit(lambda x, n: jax.lax.fori_loop(
        0, n, lambda i, y: jnp.sin(y) * 2.0 + i.astype(jnp.float32), x))
    x = jnp.ones((4096,), jnp.float32)
    jax.block_until_ready(fn(x, 7))
    with jax.profiler.trace(str(tmp_path)):
        jax.block_until_ready(fn(x, 7))
    excl, calls = _cpu_profile().kernel_table(str(tmp_path))
    assert 7 in calls.values(), calls
    assert all(v >= 0 for v in excl.values())


def _walker_policies():
    """benchmarks/walker_policies.py as a module."""
    return _bench_module("walker_policies")


def test_es_perturbations_are_antithetic_and_stay_on_the_links():
    es = _walker_policies()
    mask = jnp.zeros((4, 4), bool).at[0, 2].set(True).at[1, 3].set(True)
    eps = es.perturbations(mask, jax.random.key(0), 0.1, 3)
    chex.assert_shape(eps, (6, 4, 4))
    chex.assert_trees_all_close(eps[:3], -eps[3:])
    assert float(jnp.abs(jnp.where(mask, 0.0, eps)).max()) == 0.0
    assert float(jnp.abs(eps[:, 0, 2]).min()) > 0.0


def test_es_direction_climbs_a_concave_fitness():
    """On f(w) = −|w − w*|² the ES direction points towards w*, and the centred
    ranks span [−0.5, 0.5] whatever the fitness' scale."""
    es = _walker_policies()
    ranks = es.centred_ranks(jnp.array([3.0, -7.0, 1e6, 0.5]))
    chex.assert_trees_all_close(ranks, jnp.array([1 / 6, -0.5, 0.5, -1 / 6]))
    mask = jnp.ones((2, 2), bool)
    target, w = jnp.array([[1.0, -2.0], [0.5, 3.0]]), jnp.zeros((2, 2))
    eps = es.perturbations(mask, jax.random.key(1), 0.1, 200)
    fitness = -jnp.sum((w[None] + eps - target[None]) ** 2, axis=(1, 2))
    step = es.es_direction(eps, fitness, 0.1)
    cosine = jnp.sum(step * target) / jnp.linalg.norm(step) / jnp.linalg.norm(target)
    assert float(cosine) > 0.9, float(cosine)


def test_basin_bins_give_the_union_the_best_network_and_the_mean():
    """benchmarks/walker_basins.py: equal-count bins of a start offset, with the
    union, the best network's and the mean rate in each."""
    basins = _bench_module("walker_basins")
    x = np.linspace(-1.0, 1.0, 8)
    success = np.array([x > 0.8,                  # start 7 only
                        x < -0.8,                 # start 0 only
                        (x > -0.5) & (x < 0.2)])  # starts 2, 3, 4: the best
    rows = basins.by_bins(success, x, bins=4)
    assert [r["starts"] for r in rows] == [2, 2, 2, 2]
    chex.assert_trees_all_close([r["union"] for r in rows], [0.5, 1.0, 0.5, 0.5])
    chex.assert_trees_all_close([r["best"] for r in rows], [0.0, 1.0, 0.5, 0.0])
    chex.assert_trees_all_close([r["mean"] for r in rows], [1 / 6, 1 / 3, 1 / 6, 1 / 6])
    # Bins follow the sorted offset, not the starts' order.
    flipped = basins.by_bins(success, -x, bins=2)
    chex.assert_trees_all_close(
        [(r["lo"], r["hi"], r["union"], r["best"], r["mean"]) for r in flipped],
        [(-1.0, -1 / 7, 0.5, 0.25, 1 / 6), (1 / 7, 1.0, 0.75, 0.5, 0.25)])


def test_robust_census_counts_every_network_and_reads_the_best_rated_one():
    """benchmarks/robust_census.py: the per-generation record counts networks at
    each rate threshold and says whether the best-rated one also walks from the
    standard start."""
    census = _bench_module("robust_census")
    rate = np.array([0.1, 0.65, 0.3, 0.5, 0.0])
    walks = np.array([True, False, False, True, True])
    passed = np.array([False, False, False, True, False])
    rec = census.summarise(7, rate, walks, passed)
    assert rec == {"generation": 7, "at_least_0.3": 3, "at_least_0.5": 2,
                   "at_least_0.6": 1, "best_rate": 0.65, "standard_walkers": 3,
                   "best_rated_walks": False, "passed_test": 1}
    assert census.summarise(8, rate, ~walks, passed)["best_rated_walks"] is True


def test_unlearned_census_tells_walks_that_learning_made_from_inherited_ones():
    """benchmarks/robust_census.py --unlearned: networks that walk before their
    generation's learning, after it, both, and only after, and whether the network
    the run saves (the best-scored that passed) walked before."""
    census = _bench_module("robust_census")
    before = np.array([True, True, False, False, False])
    after = np.array([True, False, True, True, False])
    passed = np.array([1, 0, 1, 0, 0], bool)
    score = np.array([0.5, 9.0, 0.7, 0.1, 0.0])  # the saved one: the best that passed
    rec = census.count_walkers(3, before, after, passed, score)
    assert rec == {"generation": 3, "walk_unlearned": 2, "walk_learned": 3,
                   "walk_both": 1, "walk_only_learned": 2, "passed_test": 2,
                   "passed_only_learned": 1, "saved_walked_unlearned": False}
    rec = census.count_walkers(3, before, after, passed, score + [0.3, 0, 0, 0, 0])
    assert rec["saved_walked_unlearned"] is True
    none = np.zeros(5, bool)
    assert census.count_walkers(4, before, after, none, score)[
        "saved_walked_unlearned"] is None


def test_weight_noise_copies_move_only_the_links_and_keep_copy_zero():
    noise = _bench_module("weight_noise")
    neat = G.NeatParams(n_inputs=2, n_outputs=3, n_max=8, c_max=12)
    nodes = [{"id": i, "kind": k} for i, k in enumerate((1, 1, 4, 2, 2, 2))]
    genes = [{"innovation": 3 * f + t, "from": f, "to": t, "weight": 1.0 + f + t,
              "enabled": f != 1 or t != 4} for f in range(3) for t in range(3, 6)]
    genome = genome_io.genome_from_json({"nodes": nodes, "genes": genes}, neat)
    dense = net.dense_weights(genome)
    w, kinds, iters = noise.noisy_copies(jax.random.key(1), genome,
                                         jnp.float32(0.1), 5)
    chex.assert_shape(w, (5, *dense.shape))
    chex.assert_trees_all_equal(w[0], dense)  # copy 0 is the network itself
    linked = np.asarray(dense != 0)
    assert linked.sum() == 8  # the eight enabled genes
    moved = np.asarray(w[1:]) != np.asarray(dense)
    assert moved[:, linked].all() and not moved[:, ~linked].any()
    chex.assert_trees_all_equal(kinds[3], genome.node_kind)
    chex.assert_trees_all_equal(iters[3], G.max_iterations(genome))


def test_weight_noise_at_sigma_zero_replays_the_saved_networks_episode(
        tmp_path_factory):
    noise = _bench_module("weight_noise")
    run = shared_run(tmp_path_factory, "pendulum")
    base, still = noise.basin(str(run), (0.0,), 4)
    summary = json.loads((run / "summary.json").read_text())
    assert not summary["solved"]  # so its greedy episode plays to the end, as here
    assert math.isclose(base["return"], summary["greedy"]["return"], rel_tol=1e-6)
    assert base["succeed"] == summary["greedy"]["success"]
    assert still["succeed"] == 3 * base["succeed"] and still["of"] == 3
    assert math.isclose(still["median_return"], base["return"], rel_tol=1e-6)


def test_weight_noise_plots_each_run_and_checks_its_labels(tmp_path, monkeypatch,
                                                           capsys):
    noise = _bench_module("weight_noise")
    rows = [{"sigma": "base", "succeed": True, "return": 1.0},
            {"sigma": 0.01, "succeed": 9, "of": 10, "median_return": 1.0},
            {"sigma": 0.1, "succeed": 2, "of": 10, "median_return": 0.5}]
    out = tmp_path / "basins.png"
    noise.plot([("solution", rows), ("other", rows)], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    monkeypatch.setattr(sys, "argv", ["weight_noise.py", "A", "B", "--labels", "x"])
    with pytest.raises(SystemExit):
        noise.main()
    assert "--labels: 1 labels for 2 run directories" in capsys.readouterr().err

"""neatq_jax against the thesis' timings (SPEC §7), with same-machine peers.

    python benchmarks/vs_thesis.py           # full thesis scale, ~10 min on 2 cores
    python benchmarks/vs_thesis.py --quick   # scaled down, < 5 min on 2 cores
    neatq bench --quick                      # the same, through the CLI

Workloads: tabular Q-learning, 1 learner x 1,000,000 episodes on the C++ listing's
pendulum (thesis ~5 min, C++); NEAT+Q pendulum, one generation of pop 1000 x 100
episodes (thesis ~40 min, MATLAB); NEAT+Q walker, pop 500 x 20 episodes per
individual until the first 30 s walk, over several seeds (thesis: generation 23 after
12 h 20 min of MATLAB). Peers, measured in the same run: the plain NumPy walker
NEAT+Q loop of ``numpy_walker_peer.py`` and neat-python on XOR at pop 150. Results go
to ``benchmarks/results/<date>-<host>[-quick].json`` and ``.md``; see
benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

# Before JAX starts: one XLA host device per core, so selection groups run in parallel.
import neatq_jax._host_devices  # noqa: F401

# isort: split
from neatq_jax import config as C
from neatq_jax import experiments
from neatq_jax import qtable as Q
from neatq_jax.tasks import pendulum as pendulum_task

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def sibling(name: str) -> ModuleType:
    """Import ``benchmarks/<name>.py`` under a unique module name.

    By path, because plain ``import genome`` could pick up another ``genome``
    (tests/genome under pytest).
    """
    key = f"neatq_bench_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, HERE / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


genome_bench = sibling("genome")
neatq_pendulum = sibling("neatq_pendulum")
neatq_walker = sibling("neatq_walker")
numpy_walker_peer = sibling("numpy_walker_peer")
qtable_bench = sibling("qtable")
machine_info = sibling("_machine").machine_info
_engine = sibling("_engine")
NoSuccess, time_generation = _engine.NoSuccess, _engine.time_generation

SCHEMA_VERSION = 1
THESIS_TABULAR_EPISODES = 1_000_000
THESIS_PENDULUM = (1000, 100)  # pop x episodes per individual
THESIS_WALKER_GENERATIONS = 23
THESIS_WALKER_SEEDS = 3  # our choice: the thesis reports one run
XOR_POP = 150

# Sizes per mode; explicit flags override them. "tiny" is for tests/test_bench.py.
MODES: dict[str, dict[str, Any]] = {
    "full": dict(tabular_episodes=1_000_000, tabular_chunk=50_000, pendulum_pop=1000,
                 pendulum_episodes=100, walker_seeds=3, walker_generations=100,
                 walker_lanes=100, walker_set=[], peer_seconds=20.0,
                 xor_generations=30),
    "quick": dict(tabular_episodes=50_000, tabular_chunk=50_000, pendulum_pop=1000,
                  pendulum_episodes=5, walker_seeds=1, walker_generations=15,
                  walker_lanes=100, walker_set=[], peer_seconds=5.0,
                  xor_generations=10),
    "tiny": dict(tabular_episodes=200, tabular_chunk=200, pendulum_pop=16,
                 pendulum_episodes=2, walker_seeds=1, walker_generations=1,
                 walker_lanes=8, peer_seconds=0.3, xor_generations=1,
                 walker_set=["neat.pop_size=16", "neatq.episodes_per_individual=1",
                             "walker.episode_seconds=0.1"]),
}  # fmt: skip


def _timing(
    label: str,
    thesis_s: float,
    thesis_label: str,
    *,
    compile_s: float,
    run_s: float,
    env_steps: int,
    episodes: int,
    generations: int | None,
    factor: float,
    tts: list[float],
    tts_basis: str,
    scale_note: str,
) -> dict[str, Any]:
    """One workload's results block (the same keys for every workload)."""
    run_full = run_s * factor
    median = statistics.median(tts)
    return {
        "label": label,
        "scaled": bool(scale_note),
        "scale_note": scale_note,
        "thesis": {"seconds": thesis_s, "label": thesis_label},
        "measured": {
            "compile_s": compile_s,
            "run_s": run_s,
            "wall_s": compile_s + run_s,
            "env_steps": env_steps,
            "episodes": episodes,
            "generations": generations,
        },
        "compile_s": compile_s,
        "full_scale": {
            "run_s": run_full,
            "wall_s": compile_s + run_full,
            "extrapolation_factor": factor,
        },
        "env_steps_per_s": env_steps / run_s,
        "episodes_per_s": episodes / run_s,
        "generations_per_hour": (
            None if generations is None else 3600 * generations / run_s
        ),
        "time_to_solution_s": {
            "median": median,
            "min": min(tts),
            "max": max(tts),
            "n": len(tts),
            "basis": tts_basis,
        },
        "speedup_vs_thesis": thesis_s / median,
        "speedup_vs_thesis_excl_compile": thesis_s / max(median - compile_s, 1e-9),
    }


def bench_tabular(episodes: int, chunk: int) -> dict[str, Any]:
    """One tabular learner on the C++ listing's pendulum (m = 15, L = 1.5)."""
    env = pendulum_task.make_params(Q.physics_from_listing(), variant="tabular")
    qp = Q.QParams(episodes=THESIS_TABULAR_EPISODES)
    r = qtable_bench.full_run(env, qp, chunk=chunk, episodes=episodes)
    factor = THESIS_TABULAR_EPISODES / episodes
    note = ""
    if factor != 1:
        note = (
            f"scaled: {episodes:,} of {THESIS_TABULAR_EPISODES:,} episodes; "
            f"full-run time extrapolated x{factor:g}"
        )
    out = _timing(
        f"tabular Q-learning, 1 learner x {THESIS_TABULAR_EPISODES:,} episodes "
        "(C++ listing pendulum)",
        qtable_bench.THESIS_CPP_S, "~5 min, C++ (2007)",
        compile_s=r["compile_s"], run_s=r["run_s"], env_steps=r["useful_steps"],
        episodes=episodes, generations=None, factor=factor,
        tts=[r["compile_s"] + r["run_s"] * factor],
        tts_basis="fixed workload: the whole 1,000,000-episode run",
        scale_note=note,
    )  # fmt: skip
    out["step_slots_per_s"] = r["step_slots"] / r["run_s"]
    return out


def bench_pendulum(pop: int, episodes: int) -> dict[str, Any]:
    """One NEAT+Q pendulum generation (pendulum_neatq_thesis.toml: IE, 250 lanes)."""
    cfg, exp = experiments.load(
        ROOT / "configs" / "pendulum_neatq_thesis.toml",
        [f"neat.pop_size={pop}", f"neatq.episodes_per_individual={episodes}"],
    )
    program = exp.program(cfg, None)
    # Success never reported: the generation plays its whole budget.
    r = time_generation(program.neat, program.engine, NoSuccess(program.task),
                        program.hp)
    full_eps = THESIS_PENDULUM[0] * THESIS_PENDULUM[1]
    factor = full_eps / r["episodes"]
    note = ""
    if factor != 1:
        note = (
            f"scaled: pop {pop} x {episodes} of {THESIS_PENDULUM[1]} episodes "
            f"({r['episodes']:,} of {full_eps:,} episodes); generation time "
            f"extrapolated x{factor:g}"
        )
    out = _timing(
        f"NEAT+Q pendulum, one generation of pop {THESIS_PENDULUM[0]} x "
        f"{THESIS_PENDULUM[1]} episodes ({program.engine.selection}, "
        f"{program.engine.num_lanes(pop)} lanes)",
        neatq_pendulum.THESIS_MATLAB_S, "~40 min, MATLAB (2007)",
        compile_s=r["compile_s"], run_s=r["run_s"], env_steps=r["env_steps"],
        episodes=r["episodes"], generations=None, factor=factor,
        tts=[r["compile_s"] + r["run_s"] * factor],
        tts_basis=f"fixed workload: one generation of {full_eps:,} episodes "
        "(success stop switched off; the thesis solved in generation 1)",
        scale_note=note,
    )  # fmt: skip
    out["generations_per_hour"] = 3600 / out["full_scale"]["run_s"]
    out["lane_utilisation"] = r["utilisation"]
    return out


def _walker_seed(seed: int, sets: list[str], cache_root: Path) -> dict[str, Any]:
    """One walker seed's row: ``neatq train`` in a fresh process with an empty
    compilation cache (cold), then again with the cache that run left (warm)."""
    cache = str(cache_root / f"cache{seed}")
    s = neatq_walker.train_process(neatq_walker.DEFAULT_CONFIG, seed, cache,
                                   cache_root / f"cold{seed}", sets)
    warm = neatq_walker.train_process(neatq_walker.DEFAULT_CONFIG, seed, cache,
                                      cache_root / f"warm{seed}", sets)
    gens = s["generations_run"]
    run_s = s["wall_time_s"] - s["compile_time_s"]
    solved = bool(s["solved"])
    # An unsolved seed: its time per generation times the thesis' 23 (at least).
    need = gens if solved else max(gens, THESIS_WALKER_GENERATIONS)
    startup = s["process_s"] - s["wall_time_s"]  # JAX start, config, artefacts
    return {
        "seed": seed,
        "solved": solved,
        "generation_solved": s["generation_solved"],
        "generations_run": gens,
        "compile_s": s["compile_time_s"],
        "run_s": run_s,
        "wall_s": s["wall_time_s"],
        "process_cold_s": s["process_s"],
        "process_warm_s": warm["process_s"],
        "s_per_generation": run_s / gens,
        "env_steps": s["env_steps"],
        "episodes": s["episodes"],
        "env_steps_per_s": s["env_steps"] / run_s,
        "lane_utilisation": s["lane_utilisation"],
        "run_to_solution_s": run_s / gens * need,
        "time_to_solution_s": startup + s["compile_time_s"] + run_s / gens * need,
        "extrapolated": not solved,
    }  # fmt: skip


def bench_walker(
    seeds: int,
    generations: int,
    lanes: int,
    overrides: list[str],
    between: Callable[[], None] = lambda: None,
) -> dict[str, Any]:
    """NEAT+Q walker (configs/walker_neatq_thesis.toml) to the first 30 s walk, per
    seed, each seed in fresh processes (cold, then warm compilation cache).

    ``between()`` runs before each seed and after the last (the peer's slices).
    """
    notes = []
    if overrides:
        notes.append("config overrides " + " ".join(overrides))
    if seeds < THESIS_WALKER_SEEDS:
        notes.append(f"{seeds} of {THESIS_WALKER_SEEDS} seeds")
    if generations < THESIS_WALKER_GENERATIONS:
        notes.append(f"at most {generations} generations per seed")
    rows = []
    cache_root = Path(tempfile.mkdtemp(prefix="neatq-bench-"))
    sets = [f"neatq.generations={generations}", f"neatq.lanes={lanes}", *overrides]
    for seed in range(seeds):
        between()
        rows.append(_walker_seed(seed, sets, cache_root))
        r = rows[-1]
        _say(
            f"  walker seed {seed}: solved={r['solved']} generation "
            f"{r['generation_solved'] or '-'} / {r['generations_run']} run, "
            f"{r['process_cold_s']:.1f} s cold, {r['process_warm_s']:.1f} s warm "
            "(fresh processes)"
            + ("" if r["solved"] else " (not solved: time extrapolated to 23 gen.)"),
            ("scaled: " + "; ".join(notes)) if notes else "",
        )
    between()
    unsolved = [r["seed"] for r in rows if r["extrapolated"]]
    if unsolved:
        notes.append(
            f"seeds {unsolved} unsolved after {generations} generations: "
            f"time extrapolated to >= {THESIS_WALKER_GENERATIONS} generations"
        )
    note = ("scaled: " + "; ".join(notes)) if notes else ""
    run_s = sum(r["run_s"] for r in rows)
    compile_s = statistics.median(r["compile_s"] for r in rows)
    out = _timing(
        "NEAT+Q walker, pop 500 x 20 episodes/individual until the first 30 s walk "
        f"(IE, {lanes} lanes)",
        neatq_walker.THESIS_S, "12 h 20 min, MATLAB (2007), solved at generation 23",
        compile_s=compile_s, run_s=run_s,
        env_steps=sum(r["env_steps"] for r in rows),
        episodes=sum(r["episodes"] for r in rows),
        generations=sum(r["generations_run"] for r in rows), factor=1.0,
        tts=[r["time_to_solution_s"] for r in rows],
        tts_basis=f"median and range over {seeds} seeds: the whole fresh process "
        "(cold compilation cache) to the first 30 s episode",
        scale_note=note,
    )  # fmt: skip
    # The sum over seeds is not one run: full scale is the median seed's.
    out["full_scale"] = {
        "run_s": statistics.median(r["run_to_solution_s"] for r in rows),
        "wall_s": out["time_to_solution_s"]["median"],
        "extrapolation_factor": 1.0,
    }
    out["measured"]["wall_s"] = sum(r["wall_s"] for r in rows)  # all seeds
    per_gen = statistics.median(r["s_per_generation"] for r in rows)
    out["s_per_generation_median"] = per_gen
    out["speedup_per_generation"] = neatq_walker.THESIS_PER_GEN_S / per_gen
    out["seeds"] = rows
    out["process_warm_s_median"] = statistics.median(r["process_warm_s"] for r in rows)
    out["process_cold_s_median"] = statistics.median(r["process_cold_s"] for r in rows)
    return out


class NumpyPeer:
    """The NumPy walker peer, measured in slices between the walker seeds.

    Interleaving puts the peer's and our walker's timings under the same machine
    load, which on a shared machine matters more than the measuring time.
    """

    def __init__(self, seconds: float, slices: int) -> None:
        self.slice_s = seconds / slices
        self.runs: list[dict[str, float]] = []

    def measure_slice(self) -> None:
        """Run the peer for one slice."""
        self.runs.append(numpy_walker_peer.measure(self.slice_s, seed=len(self.runs)))

    def result(self, walker: dict[str, Any]) -> dict[str, Any]:
        """The peer's throughput and ours ÷ the peer's."""
        steps = sum(r["env_steps"] for r in self.runs)
        secs = sum(r["seconds"] for r in self.runs)
        peer = steps / secs
        ours = walker["env_steps_per_s"]
        rates = [r["env_steps_per_s"] for r in self.runs]
        return {
            "label": "plain NumPy walker NEAT+Q loop, one network at a time, float64",
            "peer_env_steps_per_s": peer,
            "peer_env_steps_per_s_slices": rates,
            "peer_env_steps": steps,
            "peer_episodes": sum(r["episodes"] for r in self.runs),
            "peer_seconds": secs,
            "ours_env_steps_per_s": ours,
            "ratio": ours / peer,
            "ratio_range": [ours / max(rates), ours / min(rates)],
            "ratio_meaning": "our walker env-steps/s / the peer's, the peer measured "
            "in slices before, between and after the walker seeds",
            "peer_time_for_our_walker_steps_s": walker["measured"]["env_steps"] / peer,
        }


def peer_neat_python(generations: int) -> dict[str, Any]:
    """neat-python XOR at pop 150 against our XOR, per generation."""
    ours = genome_bench.ours_xor_generation(XOR_POP, generations)
    theirs = genome_bench.neat_python_xor_generation(XOR_POP, generations)
    out = {
        "label": f"XOR generation (evaluation + reproduction), pop {XOR_POP}",
        "available": theirs is not None,
        "generations": generations,
        "ours_s_per_generation": ours,
        "peer_s_per_generation": theirs,
        "ratio": None if theirs is None else theirs / ours,
        "ratio_meaning": "neat-python s/generation / ours (same run)",
    }
    if theirs is None:
        out["note"] = "neat-python not installed (`pip install neat-python`): skipped"
    return out


def _f(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def _say(text: str, note: str = "") -> None:
    """Print a line; a scaled workload's lines all carry its scale note."""
    print(text + (f"   [{note}]" if note else ""))


HEAD = ("compile s", "run s", "wall s", "M steps/s", "episodes/s", "gen/h",
        "to solution s", "thesis s", "speedup")  # fmt: skip


def _row_cells(w: dict[str, Any]) -> list[str]:
    t = w["time_to_solution_s"]
    full = w["full_scale"]
    return [
        _f(w["compile_s"]),
        _f(full["run_s"]),
        _f(full["wall_s"]),
        _f(w["env_steps_per_s"] / 1e6, ".3f"),
        _f(w["episodes_per_s"], ",.0f"),
        _f(w["generations_per_hour"], ",.1f"),
        _f(t["median"]) + ("" if t["n"] == 1 else f" ({_f(t['min'])}-{_f(t['max'])})"),
        _f(w["thesis"]["seconds"], ".0f"),
        f"{w['speedup_vs_thesis']:,.0f}x",
    ]


def print_workload(w: dict[str, Any]) -> None:
    """The table of one workload."""
    note = w["scale_note"]
    print()
    _say(f"== {w['label']}; thesis {w['thesis']['label']}", note)
    _say("  " + " ".join(f"{h:>13}" for h in HEAD), note)
    _say("  " + " ".join(f"{c:>13}" for c in _row_cells(w)), note)
    if "seeds" in w:
        for r in w["seeds"]:
            _say(
                f"    seed {r['seed']}: solved {r['solved']} at generation "
                f"{r['generation_solved'] or '-'}, {r['generations_run']} run, "
                f"{r['s_per_generation']:.2f} s/gen, "
                f"{r['env_steps_per_s'] / 1e6:.3f} M steps/s, "
                f"time to solution {r['time_to_solution_s']:.1f} s"
                + (" (extrapolated)" if r["extrapolated"] else ""),
                note,
            )
        _say(
            f"    {w['s_per_generation_median']:.2f} s/generation vs the thesis' "
            f"{neatq_walker.THESIS_PER_GEN_S:.0f} s: "
            f"{w['speedup_per_generation']:,.0f}x",
            note,
        )
    _say(
        f"  speedup vs thesis {w['speedup_vs_thesis']:,.1f}x incl. compile, "
        f"{w['speedup_vs_thesis_excl_compile']:,.1f}x excl.; time to solution: "
        f"{w['time_to_solution_s']['basis']}",
        note,
    )


def print_peers(peers: dict[str, Any], note: str) -> None:
    """The same-run peer ratios."""
    print()
    n = peers["numpy_walker"]
    _say("== same-machine peers, measured in this run", note)
    _say(
        f"  NumPy walker NEAT+Q loop: {n['peer_env_steps_per_s']:,.0f} env-steps/s; "
        f"ours {n['ours_env_steps_per_s']:,.0f} -> ours / peer = {n['ratio']:,.1f}x "
        f"({n['ratio_range'][0]:,.1f}-{n['ratio_range'][1]:,.1f}x over the peer's "
        f"{len(n['peer_env_steps_per_s_slices'])} slices; it would need "
        f"{n['peer_time_for_our_walker_steps_s'] / 3600:.2f} h for this run's "
        "walker steps)",
        note,
    )
    x = peers["neat_python_xor"]
    if x["available"]:
        _say(
            f"  XOR pop {XOR_POP}: neat-python {x['peer_s_per_generation'] * 1e3:.1f} "
            f"ms/gen, ours {x['ours_s_per_generation'] * 1e3:.1f} ms/gen -> "
            f"ours / neat-python throughput = {x['ratio']:.1f}x",
            note,
        )
    else:
        _say(
            f"  XOR pop {XOR_POP}: ours {x['ours_s_per_generation'] * 1e3:.1f} ms/gen; "
            f"{x['note']}",
            note,
        )


def markdown(res: dict[str, Any]) -> str:
    """The results as a Markdown page."""
    m = res["machine"]
    lines = [
        f"# neatq_jax vs the thesis: {res['date']} on {res['host']} ({res['mode']})",
        "",
        f"Command: `{res['command']}`",
        "",
        f"Machine: {m['cpu']} (family {m.get('cpu_family')}, {m.get('simd')}), "
        f"{m['cores']} cores, {m['ram_gib']} GiB RAM, "
        f"{m['backend']} x {m['devices']} device(s), jax {m['jax']}, jaxlib "
        f"{m['jaxlib']}, Python {m['python']}; load average "
        f"{m['load_average_start']} at the start, {m['load_average_end']} at the end."
        + (f" **{m['load_note']}**" if m.get("load_note") else ""),
        "",
        "| workload | thesis | compile s | run s | wall s | M env-steps/s | "
        "episodes/s | generations/h | time to solution s | speedup vs thesis | "
        "scale |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for w in res["workloads"].values():
        c = _row_cells(w)
        lines.append(f"| {w['label']} | {w['thesis']['label']} | "
                     + " | ".join(c[:7]) + f" | {c[8]} | "
                     + (w["scale_note"] or "full scale") + " |")  # fmt: skip
    walker = res["workloads"]["walker"]
    lines += [
        "",
        f"Walker per seed ({walker['scale_note'] or 'full scale'}):",
        "",
        "| seed | solved | generation | generations run | compile s (measured) | "
        "wall s (measured) | "
        "s/generation | M env-steps/s | lane util. | time to solution s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in walker["seeds"]:
        lines.append(
            f"| {r['seed']} | {r['solved']} | {r['generation_solved'] or '-'} | "
            f"{r['generations_run']} | {r['compile_s']:.1f} | {r['wall_s']:.1f} | "
            f"{r['s_per_generation']:.2f} | {r['env_steps_per_s'] / 1e6:.3f} | "
            f"{r['lane_utilisation']:.3f} | {r['time_to_solution_s']:.1f}"
            + (" (extrapolated)" if r["extrapolated"] else "")
            + " |"
        )
    n, x = res["peers"]["numpy_walker"], res["peers"]["neat_python_xor"]
    peer_note = res["peers"]["scale_note"] or "full length"
    lines += [
        "",
        f"Walker: {walker['s_per_generation_median']:.2f} s per generation (median) "
        f"vs the thesis' {neatq_walker.THESIS_PER_GEN_S:.0f} s: "
        f"{walker['speedup_per_generation']:,.0f}x.",
        "",
        f"Same-machine peers, measured in this run ({peer_note}):",
        "",
        "| peer | peer | ours | ours / peer |",
        "|---|---|---|---|",
        f"| {n['label']} | {n['peer_env_steps_per_s']:,.0f} env-steps/s | "
        f"{n['ours_env_steps_per_s']:,.0f} env-steps/s | {n['ratio']:,.1f}x "
        f"({n['ratio_range'][0]:,.1f}-{n['ratio_range'][1]:,.1f}x by peer slice) |",
        f"| neat-python 2.0, {x['label']} | "
        + (f"{x['peer_s_per_generation'] * 1e3:.1f} ms/gen" if x["available"]
           else "not installed")
        + f" | {x['ours_s_per_generation'] * 1e3:.1f} ms/gen | "
        + (f"{x['ratio']:.1f}x" if x["available"] else "-") + " |",
        "",
        "Time to solution: tabular and pendulum are fixed workloads (the whole run, "
        "one generation); the walker's is the wall time to the first 30 s episode. "
        "The thesis ran on 2007 hardware, so its ratios are indicative; the peer "
        "ratios compare code on the same machine in the same run.",
    ]  # fmt: skip
    return "\n".join(lines) + "\n"


class _Parser(argparse.ArgumentParser):
    """Errors in one line (``neatq bench: error: ...``), as the ``neatq`` CLI."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


def _parser(prog: str | None) -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog, description=__doc__.splitlines()[0],
        epilog="Figures and extrapolation: benchmarks/README.md.",
    )  # fmt: skip
    p.add_argument(
        "--quick",
        action="store_true",
        help="scaled down (< 5 min on 2 cores); every line says how",
    )
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--out",
        type=Path,
        default=HERE / "results",
        help="results folder (default: benchmarks/results)",
    )
    p.add_argument("--tabular-episodes", type=int)
    p.add_argument("--tabular-chunk", type=int, help=argparse.SUPPRESS)
    p.add_argument("--pendulum-pop", type=int)
    p.add_argument("--pendulum-episodes", type=int, help="episodes per individual")
    p.add_argument("--walker-seeds", type=int, help="seeds 0..N-1")
    p.add_argument("--walker-generations", type=int, help="generation cap per seed")
    p.add_argument("--walker-lanes", type=int)
    p.add_argument(
        "--walker-set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="walker config override (repeatable)",
    )
    p.add_argument("--peer-seconds", type=float, help="NumPy peer measuring time")
    p.add_argument("--xor-generations", type=int)
    return p  # fmt: skip


def _check(parser: argparse.ArgumentParser, size: dict[str, Any]) -> None:
    """Fail in one line, before anything runs, on sizes or overrides that can't work."""
    for k, v in size.items():
        if k != "walker_set" and not v > 0:
            parser.error(f"--{k.replace('_', '-')}: must be > 0, got {v}")
    chunk = min(size["tabular_chunk"], size["tabular_episodes"])
    if size["tabular_episodes"] % chunk:
        parser.error(f"--tabular-episodes: must be a multiple of {chunk:,}")
    size["tabular_chunk"] = chunk
    try:
        experiments.load(ROOT / "configs" / "walker_neatq_thesis.toml",
                         size["walker_set"])
    except C.ConfigError as err:
        parser.error(f"--walker-set: {err}")


def _peers(size: dict[str, Any], numpy_peer: NumpyPeer, walker: dict[str, Any]
           ) -> dict[str, Any]:
    """The same-machine peers: the NumPy walker's slices and neat-python's XOR."""
    peer_note = ""
    if size["peer_seconds"] != MODES["full"]["peer_seconds"] or (
        size["xor_generations"] != MODES["full"]["xor_generations"]
    ):
        peer_note = (
            f"shortened: NumPy peer {size['peer_seconds']:g} s, XOR "
            f"{size['xor_generations']} generations (ratios are not "
            "extrapolated)"
        )
    return {
        "scale_note": peer_note,
        "numpy_walker": numpy_peer.result(walker),
        "neat_python_xor": peer_neat_python(size["xor_generations"]),
    }


def _note_load(machine: dict[str, Any], load_start: list[float]) -> None:
    """Record the end load average, and a note when the machine was shared."""
    load_end = [round(x, 2) for x in os.getloadavg()]
    machine["load_average_end"] = load_end
    if max(load_start[0], load_end[0]) > (machine["cores"] or 1):
        machine["load_note"] = (
            f"shared machine: 1-min load average up to "
            f"{max(load_start[0], load_end[0]):.1f} on {machine['cores']} cores, so "
            "absolute times are pessimistic; the same-run peer ratios are robust"
        )


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Run the workloads and peers, print the tables, write the results files."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser(prog)
    args = parser.parse_args(argv)
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    size = {k: (getattr(args, k) if getattr(args, k) is not None else v)
            for k, v in MODES[mode].items()}  # fmt: skip
    _check(parser, size)
    load_start = [round(x, 2) for x in os.getloadavg()]
    machine = {**machine_info(), "python": platform.python_version(),
               "load_average_start": load_start}  # fmt: skip
    print("machine: " + ", ".join(f"{k}={v}" for k, v in machine.items()))
    if mode != "full":
        print(
            f"mode {mode}: SCALED DOWN; each scaled line says how it was extrapolated"
        )
    t0 = time.perf_counter()
    workloads = {}
    print("\n[1/5] tabular Q-learning ...", flush=True)
    workloads["tabular"] = bench_tabular(
        size["tabular_episodes"], size["tabular_chunk"]
    )
    print_workload(workloads["tabular"])
    print("\n[2/5] NEAT+Q pendulum ...", flush=True)
    workloads["pendulum"] = bench_pendulum(
        size["pendulum_pop"], size["pendulum_episodes"]
    )
    print_workload(workloads["pendulum"])
    print("\n[3/5] NEAT+Q walker, with [4/5] the NumPy walker peer in between ...",
          flush=True)  # fmt: skip
    numpy_peer = NumpyPeer(size["peer_seconds"], size["walker_seeds"] + 1)
    workloads["walker"] = bench_walker(
        size["walker_seeds"],
        size["walker_generations"],
        size["walker_lanes"],
        size["walker_set"],
        between=numpy_peer.measure_slice,
    )
    print_workload(workloads["walker"])
    print("\n[5/5] neat-python XOR peer ...", flush=True)
    peers = _peers(size, numpy_peer, workloads["walker"])
    print_peers(peers, peers["scale_note"])
    _note_load(machine, load_start)
    now = datetime.datetime.now()
    host = socket.gethostname().split(".")[0] or "host"
    res = {
        "schema_version": SCHEMA_VERSION,
        "date": now.date().isoformat(),
        "time": now.strftime("%H:%M:%S"),
        "host": host,
        "mode": mode,
        "scaled": mode != "full" or any(w["scaled"] for w in workloads.values()),
        "command": " ".join(["python benchmarks/vs_thesis.py", *argv]),
        "sizes": size,
        "total_wall_s": time.perf_counter() - t0,
        "machine": machine,
        "workloads": workloads,
        "peers": peers,
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"{res['date']}-{host}" + ("" if mode == "full" else f"-{mode}")
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out / f"{stem}.md").write_text(markdown(res))
    print(
        f"\ntotal {res['total_wall_s']:.0f} s; wrote {args.out / stem}.json and .md"
        + (" (SCALED DOWN)" if res["scaled"] else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

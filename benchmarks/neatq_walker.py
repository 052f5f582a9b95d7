"""NEAT+Q walker speed: a lane-step profile, sustained generations, time to a walk.

    python benchmarks/neatq_walker.py --profile        # where a lane-step goes
    python benchmarks/neatq_walker.py --throughput     # whole generations vs physics
    python benchmarks/neatq_walker.py --seeds 0 1 2 3 4  # time to the first walk
    python benchmarks/neatq_walker.py --compile       # compile times
    python benchmarks/neatq_walker.py --compile-log   # where the compile goes
    python benchmarks/neatq_walker.py --cpu-profile   # kernels, runtime, libm

``--profile`` runs each phase of the engine's step alone on one selection group's
lanes, on the population of generation ``--generation`` of a real run
(benchmarks/_walker_profile.py). ``--throughput`` runs ``--generations`` whole
generations of the config (the first one compiles and is reported apart) and, in the
same process, a physics-only loop of the same lanes, so their ratio survives machine
noise. ``--seeds`` times ``neatq train CONFIG --seed N`` in a fresh process per seed,
first with an empty (cold) compilation cache, then again with the warm cache, and
the time to the walk (the cold process less the solution's evaluation after it).
``--compile`` traces, lowers and compiles the generation program with the
compilation cache off (XLA options through ``XLA_FLAGS``), runs ``--generations``
generations with it, then compiles NEAT's ``init`` and ``tell`` with three option
sets. ``--compile-log`` runs that compile in a child process with XLA's timing log
on and splits it into HLO passes and each kernel's code generation
(benchmarks/_compile_log.py).
``--cpu-profile`` runs two warm generations, traces the next one with
``jax.profiler`` (kernel launches per loop iteration, the top kernels) and samples
the following ``--generations`` with Linux ``perf`` where it is installed (the share
of XLA's kernels, its runtime, libm, Python; benchmarks/_cpu_profile.py).
The config is ``--config`` (default: the thesis comparison config).
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Before JAX starts: one XLA host device per core, so selection groups run in parallel.
import neatq_jax._host_devices  # noqa: F401

# isort: split
import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _compile_log import compile_log, parse, print_breakdown  # noqa: E402
from _cpu_profile import print_kernels, print_perf  # noqa: E402
from _machine import print_machine, train_process  # noqa: E402
from _walker_profile import lane_sweep, profile  # noqa: E402

from neatq_jax import experiments  # noqa: E402
from neatq_jax._threefry import UnrolledJit  # noqa: E402
from neatq_jax.experiments.artefacts import group_balance  # noqa: E402
from neatq_jax.experiments.neatq_program import _run_groups  # noqa: E402

# The module, not the function that neatq_jax.genome exports under that name.
evolve = importlib.import_module("neatq_jax.genome.evolve")
from neatq_jax.rundir import RunDir  # noqa: E402
from neatq_jax.tasks import base  # noqa: E402
from neatq_jax.training import train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
THESIS_S = 12 * 3600 + 20 * 60
THESIS_PER_GEN_S = THESIS_S / 23
DEFAULT_CONFIG = "walker_neatq_thesis"


def _program(config: str, overrides: list[str], seed: int = 0):
    cfg, exp = experiments.load(config, overrides, seed)
    run = RunDir.create(Path(tempfile.mkdtemp()) / "run")
    return exp.program(cfg, run)


def run_profile(args) -> None:
    """Print µs per lane-step of each phase."""
    program = _program(args.config, args.overrides)
    state = program.initial_state()
    for gen in range(1, args.generation):
        if program.done(state):
            break
        state, _ = program.run_step(state, gen)
    pop = state["neat"].population
    hidden = float(jnp.mean(jnp.sum(pop.node_kind == 3, -1)))
    r = profile(program, pop, args.steps)
    print(f"profile: generation {args.generation} population (mean {hidden:.2f} "
          f"hidden nodes), {r['lanes']} lanes of one group, {args.steps} steps; "
          "µs per lane-step, one core")
    print("     phase  µs/lane-step  ops per loop iteration (outer + nested loops)")
    for name in ("physics", "forward", "td", "act", "switch", "step"):
        outer, nested = r["ops"][name]
        print(f"  {name:>8}: {r[name]:9.3f}     {outer:4d} + {nested:d}")
    share = r["switching"]
    parts = r["forward"] + r["td"] + r["act"] + share * r["switch"]
    print(f"  act − physics (ε-greedy, trace row, selects): "
          f"{r['act'] - r['physics']:.3f} µs; some lane switches in {share:.0%} of "
          f"the steps: {share * r['switch']:.3f} µs per lane-step")
    print(f"  step − (forward + td + act + switching): {r['step'] - parts:.3f} µs "
          "(noise, solution, counters, the loop's own copies)")
    print(f"  => {1 / r['step']:.2f} M lane-steps/s per core; "
          f"{r['step'] * r['lanes'] / sum(r['ops']['step']):.2f} µs per operation")
    print("lane sweep (the group's population repeated): whole step, one core")
    for lanes, us in lane_sweep(program, pop, args.steps // 2):
        print(f"  {lanes:4d} lanes: {us:7.1f} µs per iteration, "
              f"{us / lanes:.3f} µs per lane-step")


def physics_rate(program, lanes: int, steps: int = 2000) -> float:
    """Walker transitions per second of a physics-only loop over ``lanes`` lanes."""
    task, params = program.task, program.params
    keys = jax.random.split(jax.random.key(0), lanes)
    _, env = jax.vmap(lambda k: base.reset(task, k, params))(keys)

    @UnrolledJit  # as the trainer's generation program (neatq_jax._threefry)
    def run(env):
        def body(i, env):
            act = (i + jnp.arange(lanes, dtype=jnp.int32)) % task.num_actions
            return jax.vmap(lambda k, s, a: base.transition(task, k, s, a, params)[1])(
                keys, env, act)
        return jax.lax.fori_loop(0, steps, body, env)

    jax.block_until_ready(run(env))
    t0 = time.perf_counter()
    jax.block_until_ready(run(env))
    return lanes * steps / (time.perf_counter() - t0)


def run_throughput(args) -> None:
    """Whole generations of the config, and physics alone, side by side."""
    program = _program(args.config, args.overrides)
    state = program.initial_state()
    rows = []
    for gen in range(1, args.generations + 1):
        t0 = time.perf_counter()
        state, record = program.run_step(state, gen)
        rows.append((gen, time.perf_counter() - t0, record))
        if program.done(state):
            break
    devices = 1 if program.mesh is None else program.mesh.size
    lanes = program.engine.num_lanes(program.neat.pop_size) // program.engine.groups
    phys = physics_rate(program, lanes)
    print(f"{args.config}: {program.engine.groups} groups of {lanes} lanes on "
          f"{devices} devices")
    first = rows[0]
    print(f"  generation 1 (compiles): {first[1]:.2f} s")
    rest = [r for r in rows[1:] if not r[2]["solved"]] or rows[1:]
    if not rest:
        print("  (solved in generation 1: nothing sustained to report)")
        return
    steps = sum(r[2]["env_steps"] for r in rest)
    wall = sum(r[1] for r in rest)
    play = sum(r[2]["env_steps"] / r[2]["env_steps_per_s"] for r in rest)
    print(f"  generations {rest[0][0]}-{rest[-1][0]}: {steps:,} env-steps in "
          f"{wall:.2f} s whole ({steps / wall / 1e6:.2f} M env-steps/s), engine calls "
          f"{play:.2f} s ({steps / play / 1e6:.2f} M/s), {wall / len(rest):.2f} s a "
          f"generation")
    print(f"  physics alone, {lanes} lanes, one device: {phys / 1e6:.2f} M steps/s; "
          f"engine per device {steps / play / devices / 1e6:.2f} M/s = "
          f"{steps / play / devices / phys:.2f} of physics")
    print_split(rest, wall, play, steps)


def print_split(rows: list, wall: float, play: float, steps: int) -> None:
    """Where whole generations' time goes, and what the groups' spread costs."""
    test = sum(r[2].get("greedy_test_s", 0.0) for r in rows)
    neat = sum(r[2].get("neat_s", 0.0) for r in rows)
    rest = wall - play - test - neat
    print(f"  whole generations: engine calls {play:.2f} s, greedy test {test:.2f} s, "
          f"NEAT's reproduction {neat:.2f} s, the rest {rest:.2f} s")
    frozen = sum(r[2].get("greedy_env_steps", 0) for r in rows)
    if frozen:
        print(f"  the greedy test's frozen episodes: {frozen:,} env-steps "
              f"({frozen / test / 1e6:.2f} M/s); with them, whole generations ran "
              f"{(steps + frozen) / wall / 1e6:.2f} M env-steps/s")
    balance = group_balance([r[2]["group_lane_steps"] for r in rows])
    per_gen = " ".join(f"{r[2]['group_balance']:.2f}" for r in rows)
    print(f"  group balance (mean / slowest group's loop steps × lanes) {balance:.3f}, "
          f"by generation {per_gen}")
    print(f"  => the faster groups' devices wait {1 - balance:.0%} of the engine's "
          f"time; at a balance of 1 the engine would run about "
          f"{steps / play / balance / 1e6:.2f} M env-steps/s")


def run_cpu_profile(args) -> None:
    """Kernel launches of one warm generation, then perf's split of the next."""
    program = _program(args.config, args.overrides)
    state = program.initial_state()
    for gen in (1, 2):  # the first compiles; the second warms caches
        state, _ = program.run_step(state, gen)
    lanes = program.engine.num_lanes(program.neat.pop_size) // program.engine.groups
    print(f"{args.config}: {program.engine.groups} groups of {lanes} lanes")
    state = print_kernels(program, state, 3, lanes)
    print_perf(program, state, 4, args.generations)


def run_compile(args) -> None:
    """Trace/lower and compile times of the generation program (cache off), and
    the throughput of the program compiled so."""
    jax.config.update("jax_enable_compilation_cache", False)
    program = _program(args.config, args.overrides)
    t0 = time.perf_counter()
    lowered = _run_groups.lower(*program.generation_args())
    t1 = time.perf_counter()
    program._compiled = lowered.compile()
    t2 = time.perf_counter()
    state = program.initial_state()  # compiled already: no background compile
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    print(f"  trace and lower {t1 - t0:.2f} s, compile {t2 - t1:.2f} s")
    steps = wall = 0.0
    for gen in range(1, args.generations + 1):
        t = time.perf_counter()
        state, record = program.run_step(state, gen)
        if gen > 1:  # the first call also places the inputs
            steps, wall = steps + record["env_steps"], wall + time.perf_counter() - t
        if program.done(state):
            break
    if wall:
        print(f"  generations 2-{gen}: {steps / wall / 1e6:.2f} M env-steps/s")
    _neat_compile_times(program.neat)


def run_compile_log(args) -> None:
    """The generation program's compile split into phases and kernels."""
    done = compile_log(Path(__file__), args.config, args.overrides)
    timed = [line for line in done.stdout.splitlines() if "trace and lower" in line]
    print(f"compile log of the generation program ({args.config}, cache off):")
    print("\n".join(timed))
    print_breakdown(parse(done.stderr))


def _neat_compile_times(params) -> None:
    """Compile time of NEAT's ``init`` and ``tell`` at the config's sizes, with the
    options they use (``evolve.FAST_COMPILE``) and two others."""
    # jaxlib 0.11.1 and later have no switch for the emitters (always on).
    emitters = ({"xla_cpu_use_fusion_emitters": True}
                if "xla_cpu_use_fusion_emitters" in evolve.FAST_COMPILE else {})
    options = {"FAST_COMPILE": evolve.FAST_COMPILE}
    if emitters:
        options["level 0, fusion emitters"] = {"xla_backend_optimization_level": 0,
                                               **emitters}
    options["XLA defaults"] = {"xla_backend_optimization_level": 3, **emitters}
    key = jax.random.key_data(jax.random.key(0))
    born = evolve.init.lower(key, params)
    state = born.compile()(key)
    told = evolve._tell.lower(state, jnp.zeros(params.pop_size, jnp.float32), key,
                              params)
    for name, opts in options.items():
        times = []
        for lowered in (born, told):
            t = time.perf_counter()
            lowered.compile(compiler_options=opts)
            times.append(time.perf_counter() - t)
        print(f"  NEAT at pop {params.pop_size}, {name}: init compiles in "
              f"{times[0]:.2f} s, tell in {times[1]:.2f} s")


def run_seed(seed: int, lanes: int, overrides: list[str],
             config: str = DEFAULT_CONFIG) -> dict:
    """Train one seed in this process into a temporary run dir; its summary."""
    cfg, exp = experiments.load(config, [f"neatq.lanes={lanes}", *overrides], seed)
    with tempfile.TemporaryDirectory() as tmp:
        return train_config(cfg, exp, RunDir.create(Path(tmp) / "run"))


def run_seeds(args) -> None:
    """Each seed in a fresh process, cold then warm compilation cache.

    "to walk" is the cold process less the evaluation of the solution after
    training (summary.json's ``evaluation_time_s``): process start to the end of
    the generation that found the walk.
    """
    print(f"{'seed':>4} {'solved':>6} {'gen':>4} {'cold s':>7} {'to walk':>7} "
          f"{'warm s':>7} {'compile s (cold)':>16} {'s/gen':>6} {'M steps/s':>9}")
    times: dict[str, list[float]] = {"cold": [], "to walk (cold)": [], "warm": []}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            cache = str(Path(tmp) / f"cache{seed}")
            cold = train_process(args.config, seed, cache, Path(tmp) / f"c{seed}",
                                 args.overrides)
            warm = train_process(args.config, seed, cache, Path(tmp) / f"w{seed}",
                                 args.overrides)
            to_walk = cold["process_s"] - cold["evaluation_time_s"]
            for name, value in zip(times, (cold["process_s"], to_walk,
                                           warm["process_s"]), strict=True):
                times[name].append(value)
            per_gen = ((cold["wall_time_s"] - cold["compile_time_s"])
                       / cold["generations_run"])
            print(f"{seed:>4} {str(cold['solved']):>6} "
                  f"{cold['generation_solved'] or '-':>4} {cold['process_s']:>7.1f} "
                  f"{to_walk:>7.1f} {warm['process_s']:>7.1f} "
                  f"{cold['compile_time_s']:>16.1f} "
                  f"{per_gen:>6.2f} {cold['env_steps_per_s'] / 1e6:>9.3f}")
    for name, values in times.items():
        med = statistics.median(values)
        print(f"median {name}: {med:.1f} s (range {min(values):.1f}-"
              f"{max(values):.1f}) -> {THESIS_S / med:.0f}x the thesis' 12 h 20 min")


def main() -> None:
    """Parse the mode and run it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--generation", type=int, default=5,
                        help="--profile: the population of this generation")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--throughput", action="store_true")
    parser.add_argument("--generations", type=int, default=6)
    parser.add_argument("--seeds", type=int, nargs="+")
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--compile-log", action="store_true")
    parser.add_argument("--cpu-profile", action="store_true")
    args = parser.parse_args()
    print_machine()
    if args.profile:
        run_profile(args)
    if args.throughput:
        run_throughput(args)
    if args.seeds:
        run_seeds(args)
    if args.compile:
        run_compile(args)
    if args.compile_log:
        run_compile_log(args)
    if args.cpu_profile:
        run_cpu_profile(args)
    if not (args.profile or args.throughput or args.seeds or args.compile
            or args.compile_log or args.cpu_profile):
        parser.error("give --profile, --throughput, --seeds, --compile, "
                     "--compile-log or --cpu-profile")


if __name__ == "__main__":
    main()

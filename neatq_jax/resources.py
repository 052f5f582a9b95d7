"""Resource limits, checked before a run writes anything: sizes and memory.

Every experiment's ``validate`` calls into this module, so a value that passes
the schema but cannot run (an int32 counter that would overflow, an episode of
10¹⁴ steps, a population that needs more memory than the machine has) is one
``ConfigError`` line before ``config.toml`` is written.

**Counts** are bounded where the engine counts in int32 or a value is a typo,
not a plan: steps per episode (:data:`MAX_EPISODE_STEPS`), the environment steps
of one NEAT+Q generation (:data:`MAX_GENERATION_STEPS`), tabular episodes
(:data:`MAX_EPISODES`), learners, generations and the population size.

**Memory** is estimated from the array shapes of the largest compiled program
(the NEAT+Q generation, NEAT's ``tell``, a tabular chunk) plus a fixed
:data:`OVERHEAD` for JAX itself, for the commands that train (``evaluate`` and
``config`` skip it, :func:`without_memory_check`). The estimates count each
large array with the copies XLA keeps of it and are meant to err high
(1.4-3.5× the ``memory_analysis`` of the compiled programs where measured).
A run whose estimate exceeds ``NEATQ_MEMORY_FRACTION`` (default 0.75) of the
machine's memory (physical, or the cgroup limit if lower; an accelerator's own
memory when JAX runs on one) is refused, naming the knobs to lower. Set
``NEATQ_MEMORY_FRACTION`` above 1 to allow swapping.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
from collections.abc import Iterator
from typing import Any

from neatq_jax import config as C

INT32_MAX = 2**31 - 1
MAX_EPISODE_STEPS = 10_000_000  # one episode's steps (trace rows [T, F])
# Environment steps of one generation (P × (episodes + greedy starts) × T):
# counted in int32 with headroom for lane steps (≥ environment steps).
MAX_GENERATION_STEPS = 2**30
MAX_EPISODES = INT32_MAX  # tabular episodes are numbered in int32
MAX_LEARNERS = 4096
MAX_GENERATIONS = 10_000_000
MAX_POP_SIZE = INT32_MAX  # individuals are indexed in int32; memory decides
MAX_PERTURB = 100_000  # neatq evaluate --perturb
OVERHEAD = 512 * 2**20  # JAX, XLA and the compiler, roughly
DEFAULT_MEMORY_FRACTION = 0.75
F32 = 4
_check_memory = contextvars.ContextVar("neatq_check_memory", default=True)


@contextlib.contextmanager
def without_memory_check() -> Iterator[None]:
    """Within, configs are validated without the memory estimate: for commands
    that do not train them (``neatq evaluate``, ``neatq config``), so a run made
    on a large machine can be judged on a small one."""
    token = _check_memory.set(False)
    try:
        yield
    finally:
        _check_memory.reset(token)


def bounded(name: str, value: int, hi: int, why: str) -> None:
    """Raise a one-line ConfigError unless ``1 <= value <= hi`` (``why``: what
    the value is, for the message)."""
    if not 1 <= value <= hi:
        raise C.ConfigError(f"{name}: {why} is {value:,}; it must be between 1 and "
                            f"{hi:,}")


def episode_steps(name: str, steps: float) -> int:
    """``steps`` (steps per episode, maybe a float from seconds / dt) as an int
    in [1, :data:`MAX_EPISODE_STEPS`], or a one-line ConfigError."""
    if not math.isfinite(steps) or not 1 <= steps <= MAX_EPISODE_STEPS:
        shown = f"{steps:.3g}" if isinstance(steps, float) else f"{steps:,}"
        raise C.ConfigError(f"{name}: gives {shown} steps per episode; it must be "
                            f"between 1 and {MAX_EPISODE_STEPS:,}")
    return int(steps)


# -- memory -------------------------------------------------------------------


def _cgroup_limit() -> int | None:
    for path in ("/sys/fs/cgroup/memory.max",
                 "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit():
            return int(text)
    return None


def machine_memory() -> int:
    """Bytes of memory the arrays may use: the accelerator's when JAX runs on
    one, else physical memory or the cgroup limit, whichever is lower."""
    import jax

    device = jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if stats.get("bytes_limit"):
            return int(stats["bytes_limit"])
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    limit = _cgroup_limit()
    return min(total, limit) if limit else total


def memory_fraction() -> float:
    """``NEATQ_MEMORY_FRACTION``: the share of memory a run may plan to use."""
    text = os.environ.get("NEATQ_MEMORY_FRACTION")
    if text is None:
        return DEFAULT_MEMORY_FRACTION
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise C.ConfigError(f"NEATQ_MEMORY_FRACTION: must be a number > 0, got "
                            f"{text!r}")
    return value


def _size(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def check_memory(need: int, what: str, lower: str) -> None:
    """Refuse (one-line ConfigError) a plan whose arrays need ``need`` bytes when
    that plus :data:`OVERHEAD` exceeds the allowed share of memory; ``lower``
    names the config values that would shrink it. Skipped within
    :func:`without_memory_check`."""
    if not _check_memory.get():
        return
    have, fraction = machine_memory(), memory_fraction()
    total = need + OVERHEAD
    if total > fraction * have:
        raise C.ConfigError(
            f"{what} needs ~{_size(total)} of memory; this machine has "
            f"{_size(have)} (NEATQ_MEMORY_FRACTION={fraction:g} of it may be "
            f"used); lower {lower}")


def neat_bytes(neat: Any) -> int:
    """NEAT's state and ``tell``: genes ``[P, C]`` and nodes ``[P, N]`` (a few
    copies: parents, offspring, mutations), the distance tables ``[P, C, S]``
    and add-connection's adjacency ``[P, N, N]``."""
    p, n, c, s = neat.pop_size, neat.n_max, neat.c_max, neat.s_max
    population = p * (9 * n + 18 * c)  # bytes of one copy
    return 4 * population + 13 * p * c * s + 8 * p * n * n


def neatq_generation_bytes(neat: Any, spec: Any, engine: Any,
                           greedy_episodes: int) -> int:
    """One NEAT+Q generation and the ``tell`` after it.

    Per individual ``[P, N, N]``: dense weights, masks, learned weights (in the
    loop and out of it); per lane: weights and masks ``[L, N, N]`` and the
    episode trace ``[L, T, F]``, each with the update's copy; the autodiff
    rule's unrolled relaxation ``[L, iters, N]``; the greedy test's weights
    ``[P · starts, N, N]``; then :func:`neat_bytes`.
    """
    p, n = neat.pop_size, neat.n_max
    lanes = engine.num_lanes(p)
    trace = spec.max_steps * len(spec.trace_fields) * F32
    need = 17 * p * n * n + lanes * 2 * (9 * n * n + trace)
    need += engine.groups * 2 * trace  # each group's solution trace
    if engine.td_update == "autodiff":
        need += 3 * lanes * engine.autodiff_iters * n * F32
    if engine.success == "greedy":
        need += 2 * p * greedy_episodes * n * n * F32
    return need + neat_bytes(neat)


def evaluation_bytes(n_max: int, spec: Any, episodes: int) -> int:
    """``neatq evaluate``: 101 traced rollouts ``[T, F]`` and ``episodes``
    frozen episodes, each with its own weights ``[N, N]``."""
    trace = spec.max_steps * len(spec.trace_fields) * F32
    return 101 * 2 * trace + 2 * episodes * n_max * n_max * F32


def qtable_bytes(learners: int, chunk: int, max_steps: int, table_size: int,
                 devices: int) -> int:
    """The tabular learner: tables ``[R, 60·61·3]`` (state, the chunk's output,
    the checkpoint's and the rollouts' copies), each running learner's draws for
    a chunk ``[chunk, T]`` (learners run one at a time per device), the chunk's
    per-episode stats ``[R, chunk]`` and the greedy rollouts ``[R, T]``."""
    running = min(learners, devices)
    tables = 4 * learners * table_size * F32
    draws = 2 * running * chunk * (max_steps + 2) * F32
    stats = 6 * learners * chunk * F32
    rollouts = 4 * learners * max_steps * F32
    return tables + draws + stats + rollouts


# -- per experiment -------------------------------------------------------------


def check_neat_sizes(section: dict[str, Any]) -> None:
    """The population size of a ``[neat]`` section."""
    bounded("neat.pop_size", section["pop_size"], MAX_POP_SIZE,
            "the population size")


def check_neatq(cfg: C.Config, neat: Any, spec: Any, engine: Any) -> None:
    """Counts and memory of a NEAT+Q config (``spec``: the task's episode spec)."""
    q = cfg["neatq"]
    check_neat_sizes(cfg["neat"])
    episode_steps("the task's episode length", spec.max_steps)
    bounded("neatq.generations", q["generations"], MAX_GENERATIONS,
            "the number of generations")
    greedy = q["greedy_episodes"] if engine.success == "greedy" else 0
    slots = neat.pop_size * (q["episodes_per_individual"] + greedy) * spec.max_steps
    if slots > MAX_GENERATION_STEPS:
        key = "neatq.episodes_per_individual" + (" + greedy_episodes" if greedy
                                                  else "")
        raise C.ConfigError(
            f"{key}: {neat.pop_size:,} individuals × "
            f"{q['episodes_per_individual'] + greedy:,} episodes × "
            f"{spec.max_steps:,} steps is up to {slots:,} steps per generation; "
            f"at most {MAX_GENERATION_STEPS:,} (lower neatq.episodes_per_individual,"
            " neatq.greedy_episodes or neat.pop_size)")
    need = max(neatq_generation_bytes(neat, spec, engine, greedy),
               evaluation_bytes(neat.n_max, spec, 100))
    check_memory(need, "a generation of this config",
                 "neat.pop_size, neat.n_max, neat.c_max, neat.s_max, neatq.lanes or "
                 "the episode length")


def check_xor(neat: Any) -> None:
    """Memory of NEAT on XOR: ``tell`` and the four patterns' relaxations."""
    bounded("neat.pop_size", neat.pop_size, MAX_POP_SIZE, "the population size")
    need = neat_bytes(neat) + 2 * neat.pop_size * 4 * neat.n_max * neat.n_max * F32
    check_memory(need, "a generation of this config",
                 "neat.pop_size, neat.n_max, neat.c_max or neat.s_max")


def check_qtable(q: dict[str, Any], max_steps: int, table_size: int) -> None:
    """Counts and memory of the tabular learner's ``[qlearning]`` section."""
    import jax

    bounded("qlearning.num_learners", q["num_learners"], MAX_LEARNERS,
            "the number of learners")
    bounded("qlearning.episodes", q["episodes"], MAX_EPISODES,
            "the number of episodes")
    chunk = min(q["chunk_episodes"], q["episodes"])
    need = qtable_bytes(q["num_learners"], chunk, max_steps, table_size,
                        jax.device_count())
    check_memory(need, "this tabular config",
                 "qlearning.chunk_episodes or qlearning.num_learners")


def check_perturb(n_max: int, episodes: int) -> None:
    """``neatq evaluate --perturb N`` of a NEAT+Q run with ``n_max`` node slots:
    N frozen episodes, each with its weights ``[N, N]``."""
    bounded("--perturb", episodes, MAX_PERTURB, "the number of episodes")
    token = _check_memory.set(True)
    try:
        check_memory(2 * episodes * n_max * n_max * F32, f"--perturb {episodes}",
                     "--perturb")
    finally:
        _check_memory.reset(token)

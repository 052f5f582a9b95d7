"""Where a walker generation's CPU time goes: XLA's kernels, its runtime, libm.

Used by ``benchmarks/neatq_walker.py --cpu-profile``. Two views of warm generations:

- **Kernel launches** (``jax.profiler``): one generation traced; every XLA kernel
  (thunk) the CPU runtime runs is an event, so the count per loop iteration is
  exact. Its times are the events' own, less their children's, and the tracing
  inflates small kernels, so the time column ranks, it does not measure.
- **CPU samples** (Linux ``perf``, when it is installed and allowed): the process
  sampled over the next generations, each sample's shared object sorted into
  XLA's compiled kernels, XLA's runtime (thunk dispatch, its thread pool, TopK),
  libm (the sin and cos the kernels call element by element), Python and libc.
"""

from __future__ import annotations

import collections
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import jax

# Shared object (as ``perf report --sort dso`` names it) -> component.
COMPONENTS = (
    ("[JIT]", "XLA's compiled kernels"),
    ("libjax_common", "XLA's runtime (thunk dispatch, thread pool, TopK)"),
    ("_jax", "XLA's runtime (thunk dispatch, thread pool, TopK)"),
    ("libm.", "libm (sin, cos, called per element)"),
    ("libpython", "Python (NEAT's host side, the trainer)"),
    ("libc.", "libc (memory copies, malloc)"),
)


# Trace events that are the runtime's bookkeeping, not kernels.
_NOT_KERNELS = ("end: ", "Thunk", "ThreadpoolListener")


def component(dso: str) -> str:
    """The component a shared object's name belongs to ("other" if none)."""
    for prefix, name in COMPONENTS:
        if dso.startswith(prefix):
            return name
    return "other"


def parse_perf_dso(report: str) -> dict[str, float]:
    """Percent of samples per component from ``perf report --sort dso --stdio``."""
    shares: dict[str, float] = collections.defaultdict(float)
    for line in report.splitlines():
        parts = line.split(None, 1)
        if len(parts) == 2 and parts[0].endswith("%") and not line.startswith("#"):
            shares[component(parts[1].strip())] += float(parts[0][:-1])
    return dict(shares)


def kernel_table(trace_dir: str) -> tuple[collections.Counter, collections.Counter]:
    """Exclusive nanoseconds and call counts per XLA event name, over the trace's
    XLA threads (the client's and the thread pool's)."""
    files = list(Path(trace_dir).rglob("*.xplane.pb"))
    data = jax.profiler.ProfileData.from_file(str(files[0]))
    excl: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if "XLA" not in line.name:  # XLA's client and worker threads
                continue
            stack: list[tuple[str, int]] = []
            for ev in sorted(line.events, key=lambda e: e.start_ns):
                if ev.name.startswith(_NOT_KERNELS):
                    continue
                while stack and stack[-1][1] <= ev.start_ns:
                    stack.pop()
                if stack:  # time inside a child is the child's, not the parent's
                    excl[stack[-1][0]] -= ev.duration_ns
                excl[ev.name] += ev.duration_ns
                calls[ev.name] += 1
                stack.append((ev.name, ev.end_ns))
    return excl, calls


def _loop_iterations(record: dict, lanes_per_group: int) -> float:
    """Step-loop iterations of a generation, summed over its groups."""
    return record["env_steps"] / record["lane_utilisation"] / lanes_per_group


def print_kernels(program, state, gen: int, lanes: int, top: int = 12):
    """Trace generation ``gen``; print launches per loop iteration and the top
    kernels. Returns the new state."""
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp):
            state, record = program.run_step(state, gen)
        excl, calls = kernel_table(tmp)
    iterations = _loop_iterations(record, lanes)
    launches, total = sum(calls.values()), sum(excl.values())
    print(f"  kernel launches (generation {gen}, jax.profiler): {launches:,} in "
          f"{iterations:,.0f} loop iterations = {launches / iterations:.0f} per "
          f"iteration of {lanes} lanes")
    print("  top kernels by traced time (tracing inflates small ones):")
    for name, ns in excl.most_common(top):
        print(f"    {100 * ns / total:5.1f} %  {calls[name] / iterations:6.2f} per "
              f"iteration  {ns / calls[name] / 1e3:6.2f} us a call  {name}")
    return state


def print_perf(program, state, first_gen: int, generations: int):
    """Sample the process with ``perf`` over ``generations`` generations and print
    the share of each component. Returns the new state."""
    perf = shutil.which("perf")
    if perf is None:
        print("  CPU samples: skipped (perf is not installed)")
        return state
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "perf.data")
        proc = subprocess.Popen(
            [perf, "record", "-F", "1999", "-p", str(os.getpid()), "-o", data],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(0.5)  # perf attaches before the generations start
        t0 = time.perf_counter()
        for gen in range(first_gen, first_gen + generations):
            state, _ = program.run_step(state, gen)
        wall = time.perf_counter() - t0
        proc.send_signal(signal.SIGINT)  # perf writes its data and exits
        _, err = proc.communicate(timeout=60)
        if proc.returncode not in (0, -2, 130) or not os.path.exists(data):
            print(f"  CPU samples: skipped (perf record failed: {err.strip()[-200:]})")
            return state
        report = subprocess.run(
            [perf, "report", "-i", data, "--sort", "dso", "--stdio"],
            capture_output=True, text=True, check=False).stdout
    print(f"  CPU samples (perf, generations {first_gen}-{first_gen + generations - 1}"
          f", {wall:.2f} s; both cores, idle time not sampled):")
    for name, share in sorted(parse_perf_dso(report).items(), key=lambda x: -x[1]):
        print(f"    {share:5.1f} %  {name}")
    return state

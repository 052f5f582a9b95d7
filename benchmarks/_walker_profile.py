"""Where a NEAT+Q walker lane-step's time goes (used by neatq_walker.py --profile).

Each phase of the engine's loop step (neatq_jax/neatq/engine.py) runs alone in a
compiled loop of ``steps`` iterations over one selection group's lanes, on a
population taken from a real run: the walker's transition (physics), the forward
pass, the TD update, the act phase on a fixed forward pass (physics, ε-greedy,
trace row, selects), one lane's episode end and restart per iteration (switch:
write-back, selection, reset, loading), and the whole step, which is what a
generation runs. Times are per lane-step; ``switching`` is the share of the whole
step's iterations in which some lane switches (each of those pays one switch).

Why a lane-step costs what it does: :func:`loop_ops` counts the operations XLA
runs per iteration of each phase's compiled loop (each is one kernel call on the
CPU), and :func:`lane_sweep` times the whole step on 1×, 2×, 4× the lanes (the
group's population repeated): a per-iteration time that hardly grows with the
lanes says the step is bound by the number of operations, not by arithmetic.
"""

from __future__ import annotations

import re
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from neatq_jax import genome as G
from neatq_jax._threefry import UnrolledJit
from neatq_jax.neatq import engine as E
from neatq_jax.tasks import base


def _timed(fn, carry, repeats: int = 3) -> float:
    """Best seconds of ``fn(carry)`` after a compile call."""
    jax.block_until_ready(fn(carry))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(carry))
        best = min(best, time.perf_counter() - t0)
    return best


# Setup fields that the trainer's generation program takes as arguments: traced
# here too, since XLA folds and fuses a closed-over constant differently.
_TRACED = ("params", "obs_stats", "masks", "kinds", "iters", "hidden", "key_resets",
           "key_noise", "key_steps")


class _Loop(NamedTuple):
    """A compiled phase loop with the group's traced constants bound."""

    run: Any
    traced: tuple

    def __call__(self, carry: E.Carry) -> E.Carry:
        return self.run(carry, self.traced)

    def lower(self, carry: E.Carry):
        return self.run.lower(carry, self.traced)


def phase_loops(s: E.Setup, carry0: E.Carry, steps: int) -> dict[str, Any]:
    """One jitted loop per phase, each over ``steps`` iterations of a carry like
    ``carry0``."""

    def loop(body):
        def run(c: E.Carry, traced: tuple) -> E.Carry:
            st = s._replace(**dict(zip(_TRACED, traced, strict=True)))
            return jax.lax.fori_loop(0, steps, lambda i, c: body(st, c), c)

        # Lowered as the trainer lowers its generation program (_threefry).
        return _Loop(UnrolledJit(run), tuple(getattr(s, n) for n in _TRACED))

    def physics(s: E.Setup, c: E.Carry) -> E.Carry:
        lanes = c.lanes
        keys = jax.random.split(jax.random.key(0), s.n_lanes)
        act = (c.k + jnp.arange(s.n_lanes, dtype=jnp.int32)) % s.spec.num_actions
        obs, env, *_ = jax.vmap(lambda k, st, a: base.transition(
            s.task, k, st, a, s.params))(keys, lanes.env, act)
        return c._replace(lanes=lanes._replace(env=env, obs=obs), k=c.k + 1)

    def forward(s: E.Setup, c: E.Carry) -> E.Carry:
        fwd, _, q, _ = E._forward(s, c.lanes)
        # Fold the outputs back in so the pass is not optimised away.
        obs = c.lanes.obs + 1e-9 * jnp.sum(q, -1, keepdims=True)
        return c._replace(lanes=c.lanes._replace(obs=obs), k=c.k + 1)

    def learn(s: E.Setup, c: E.Carry) -> E.Carry:
        q = jnp.full((s.n_lanes, s.spec.num_actions), 0.5, jnp.float32)
        lanes = c.lanes._replace(pending=jnp.ones_like(c.lanes.pending))
        lanes, _ = E._learn(s, lanes, c.indiv, q)
        return c._replace(lanes=lanes, k=c.k + 1)

    fwd0, y0, q0, _ = E._forward(s, carry0.lanes)  # one fixed forward pass for act

    def act(s: E.Setup, c: E.Carry) -> E.Carry:
        lanes, _ = E._act(s, c.lanes, fwd0, y0, q0, jnp.ones((s.n_lanes,), bool),
                          c.noise, c.k)
        # Keep the lanes mid-episode so every iteration acts.
        lanes = lanes._replace(ended=c.lanes.ended, bad=c.lanes.bad,
                               length=c.lanes.length)
        return c._replace(lanes=lanes, k=c.k + 1)

    def switch(s: E.Setup, c: E.Carry) -> E.Carry:
        one = (jnp.arange(s.n_lanes) == c.k % s.n_lanes) & (c.lanes.ind >= 0)
        lanes, indiv, started, counts = E._switch(s, c.lanes, c.indiv, c.started,
                                                  c.k, one, c.counts)
        return c._replace(lanes=lanes, indiv=indiv, counts=counts, k=c.k + 1)

    return {"physics": loop(physics), "forward": loop(forward), "td": loop(learn),
            "act": loop(act), "switch": loop(switch), "step": loop(E._step)}


def switching_share(s: E.Setup, carry: E.Carry, steps: int) -> float:
    """Share of ``steps`` whole-step iterations in which some lane starts anew."""

    def body(i, c_n):
        c, n = c_n
        nxt = E._step(s, c)
        restarted = (nxt.lanes.ind >= 0) & (nxt.lanes.length < c.lanes.length)
        return nxt, n + jnp.any(restarted | (nxt.lanes.ind != c.lanes.ind))

    _, n = UnrolledJit(lambda c: jax.lax.fori_loop(0, steps, body,
                                                   (c, jnp.int32(0))))(carry)
    return float(n) / steps


# HLO instructions that run no kernel of their own.
_FREE = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def _computations(hlo: str) -> dict[str, list[str]]:
    """Computation name → its instruction lines, of compiled HLO text."""
    comps: dict[str, list[str]] = {}
    name = None
    for line in hlo.splitlines():
        head = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            name = "ENTRY" if head.group(1) else head.group(2)
            comps[name] = []
        elif name and " = " in line:
            comps[name].append(line)
    return comps


def loop_ops(hlo: str) -> tuple[int, int]:
    """Operations in the body of the outermost loop of compiled ``hlo`` text, and
    in the bodies of the loops nested in it (each run once per inner iteration)."""
    comps = _computations(hlo)

    def loops_in(comp: str) -> list[str]:
        """Bodies of the loops in ``comp``, or in a call it makes (XLA wraps
        small loops in a called computation)."""
        out = []
        for ln in comps[comp]:
            if " while(" in ln:
                out.append(re.search(r"body=%?([\w.\-]+)", ln).group(1))
            elif " call(" in ln:
                out += loops_in(re.search(r"to_apply=%?([\w.\-]+)", ln).group(1))
        return out

    def ops(comp: str) -> int:
        kinds = [re.search(r"\s([a-z][\w\-]*)\(", ln.split(" = ", 1)[1])
                 for ln in comps[comp]]
        return sum(k is not None and k.group(1) not in _FREE for k in kinds)

    # XLA may wrap the loop in a computation of its own: the outermost loop is
    # the one whose body no other loop body contains.
    bodies = {b for comp in comps for b in loops_in(comp)}
    inner = {b for body in bodies for b in loops_in(body)}
    outer = max(bodies - inner, key=ops)
    return ops(outer), sum(ops(b) for b in loops_in(outer))


def _group_setup(program: Any, group: G.Population, n_lanes: int
                 ) -> tuple[E.Setup, E.Carry]:
    """The engine's constants and first carry for ``group`` on ``n_lanes`` lanes."""
    s, k_first = E._setup(group, jax.random.key(0), program.hp, program.task,
                          program.params, program.spec, program.engine, program.neat,
                          program.setup.scaling, program._obs0(), n_lanes)
    return s, E._init_carry(s, jax.vmap(G.dense_weights)(group), k_first)


def _first_group(program: Any, pop: G.Population) -> tuple[G.Population, int]:
    """``program``'s first selection group of ``pop`` and its lanes."""
    cfg = program.engine
    group = jax.tree.map(lambda x: x[: x.shape[0] // cfg.groups], pop)
    return group, cfg.num_lanes(program.neat.pop_size) // cfg.groups


def profile(program: Any, pop: G.Population, steps: int = 2000) -> dict[str, Any]:
    """Microseconds per lane-step of each phase, on ``program``'s first group of
    ``pop`` (a population of the run, shapes as the config's), and the operations
    per iteration of each phase's loop (``ops``: name → (outer, nested))."""
    group, n_lanes = _first_group(program, pop)
    s, carry = _group_setup(program, group, n_lanes)
    loops = phase_loops(s, carry, steps)
    lane_steps = steps * n_lanes
    out: dict[str, Any] = {
        name: 1e6 * _timed(fn, carry) / lane_steps for name, fn in loops.items()}
    out["ops"] = {name: loop_ops(fn.lower(carry).compile().as_text())
                  for name, fn in loops.items()}
    out["lanes"] = n_lanes
    out["switching"] = switching_share(s, carry, steps)
    return out


def lane_sweep(program: Any, pop: G.Population, steps: int = 1000,
               factors: tuple[int, ...] = (1, 2, 4)) -> list[tuple[int, float]]:
    """(lanes, µs per loop iteration) of the whole step with the first group's
    population repeated ``factor`` times and as many times the lanes."""
    group, n_lanes = _first_group(program, pop)
    rows = []
    for factor in factors:
        tiled = jax.tree.map(lambda x, f=factor: jnp.concatenate([x] * f), group)
        s, carry = _group_setup(program, tiled, n_lanes * factor)
        step = phase_loops(s, carry, steps)["step"]
        rows.append((n_lanes * factor, 1e6 * _timed(step, carry) / steps))
    return rows

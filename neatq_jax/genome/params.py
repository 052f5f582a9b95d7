"""NEAT hyper-parameters (SPEC §3; defaults are the thesis' MATLAB listing).

`NeatParams` is a frozen, hashable dataclass so that it can be a static argument of
`jax.jit`: changing any field recompiles, array shapes depend on nothing else. Each
field carries a one-line description in its metadata (`field_docs()`), which config
schemas reuse.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def _f(default: Any, doc: str) -> Any:
    """A dataclass field with a description."""
    return dataclasses.field(default=default, metadata={"doc": doc})


@dataclasses.dataclass(frozen=True)
class NeatParams:
    """Every NEAT parameter; the sizes fix the padded array shapes."""

    # Sizes (static shapes). Walker defaults: 8 inputs, 6 outputs, population 500.
    n_inputs: int = _f(8, "network inputs (the bias node comes on top)")
    n_outputs: int = _f(6, "network outputs")
    pop_size: int = _f(500, "population size P")
    n_max: int = _f(24, "node slots per genome (inputs + bias + outputs + hidden; "
                        "full: new nodes skipped)")
    c_max: int = _f(96, "connection-gene slots per genome (full: new links skipped)")
    s_max: int = _f(32, "species slots (all taken: a would-be founder joins the "
                        "closest species; summary.json capacity counts it)")

    # Speciation, eq 2.14, and threshold control.
    c1: float = _f(1.0, "distance weight of excess genes")
    c2: float = _f(1.0, "distance weight of disjoint genes")
    c3: float = _f(0.4, "distance weight of the mean weight difference")
    threshold: float = _f(3.0, "initial compatibility threshold")
    threshold_step: float = _f(0.3, "threshold change per generation toward target")
    threshold_min: float = _f(0.3, "lower bound of the threshold")
    species_target: int = _f(10, "target number of species")

    # Stagnation and refocus.
    stagnation_threshold: float = _f(1e-2, "species max fitness counts as flat within")
    stagnation_generations: int = _f(15, "flat generations until a species stagnates")
    refocus_threshold: float = _f(1e-2, "top max fitness counts as flat within")
    refocus_generations: int = _f(20, "flat generations until refocus")
    refocus_species: int = _f(2, "species that may reproduce after a refocus")
    stagnant_fitness: float = _f(0.01, "share of a stagnant species (tiny, not 0)")

    # Culling, elitism, selection.
    kill_fraction: float = _f(0.2, "fraction of each large species culled")
    kill_min_size: int = _f(5, "cull only species with more members than this")
    keep_min: int = _f(2, "members a culled species always keeps")
    elite_min_size: int = _f(5, "copy the champion of species with at least this many")
    selection_pressure: float = _f(2.0, "linear ranking pressure, in [1, 2]")

    # Crossover.
    p_crossover: float = _f(0.8, "probability an offspring comes from crossover")
    p_interspecies: float = _f(0.0, "probability the mate comes from any species")
    p_multipoint: float = _f(0.6, "matching genes from a random parent, else averaged")

    # Mutation.
    p_add_node: float = _f(0.03, "add-node probability per offspring")
    p_add_conn: float = _f(0.05, "add-connection probability per offspring")
    p_recurrency: float = _f(0.1, "probability a recurrent new link is allowed")
    p_mutate_weight: float = _f(0.9, "per-gene weight perturbation probability")
    weight_range: float = _f(5.0, "width of the weight perturbation U(±range/2)")
    init_weight_range: float = _f(1.0, "initial weights are uniform in ±this")
    weight_cap: float = _f(8.0, "weights are clipped to ±cap")
    p_reenable: float = _f(0.25, "per-gene re-enable probability of disabled genes")

    # Relaxation forward pass.
    no_change_threshold: float = _f(1e-3, "relaxation stops when all nodes move less")
    iters_per_connection: int = _f(3, "relaxation cap: this × connection genes")

    def __post_init__(self) -> None:
        """Reject inconsistent sizes and out-of-range values (ValueError)."""
        ints = {f.name for f in dataclasses.fields(self) if f.type == "int"}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ints and (not isinstance(v, int) or isinstance(v, bool)):
                raise ValueError(f"{f.name}={v!r} must be an integer")
            if f.name.startswith("p_") and not 0.0 <= v <= 1.0:
                raise ValueError(f"{f.name}={v} is not in [0, 1]")
        for name in ("n_inputs", "n_outputs", "pop_size", "s_max", "species_target",
                     "stagnation_generations", "refocus_generations",
                     "refocus_species", "iters_per_connection"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.n_max < self.n_fixed:
            raise ValueError(f"n_max={self.n_max} < inputs+bias+outputs={self.n_fixed}")
        if self.c_max < self.n_initial_connections:
            raise ValueError(
                f"c_max={self.c_max} < initial connections {self.n_initial_connections}"
            )
        if not 0.0 <= self.kill_fraction < 1.0:
            raise ValueError("kill_fraction must be in [0, 1)")
        if not 1.0 <= self.selection_pressure <= 2.0:
            raise ValueError("selection_pressure must be in [1, 2]")
        if min(self.threshold, self.threshold_min, self.weight_cap) <= 0:
            raise ValueError("threshold, threshold_min and weight_cap must be > 0")
        if not 0.0 < self.init_weight_range <= self.weight_cap:
            raise ValueError(
                f"init_weight_range={self.init_weight_range} must be in "
                f"(0, weight_cap={self.weight_cap}]"
            )
        if min(self.weight_range, self.threshold_step, self.stagnant_fitness) < 0:
            raise ValueError(
                "weight_range, threshold_step, stagnant_fitness must be >= 0"
            )

    @property
    def n_fixed(self) -> int:
        """Number of fixed node slots: inputs, bias, outputs."""
        return self.n_inputs + 1 + self.n_outputs

    @property
    def n_initial_connections(self) -> int:
        """Genes of the initial fully connected genome: (inputs+bias)·outputs."""
        return (self.n_inputs + 1) * self.n_outputs

    @property
    def history_len(self) -> int:
        """Length of the per-species max-fitness window (stagnation/refocus)."""
        return max(self.stagnation_generations, self.refocus_generations)

    def replace(self, **changes: Any) -> NeatParams:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def field_docs() -> dict[str, str]:
    """One-line description of every `NeatParams` field."""
    return {f.name: f.metadata["doc"] for f in dataclasses.fields(NeatParams)}

"""Padded-tensor NEAT: genomes as fixed-size arrays, the thesis' operators, ask/tell.

No physics and no RL live here. See `layout` for the array layout, `network` for
the relaxation forward pass and `evolve` for the public entry points.
"""

from neatq_jax.genome.evolve import (
    CAPACITY_LIMITS,
    EvolveResult,
    NeatState,
    ask,
    capacity_note,
    capacity_summary,
    evolve,
    init,
    species_sizes,
    tell,
)
from neatq_jax.genome.innovation import InnovationRecord
from neatq_jax.genome.io import GenomeError, genome_from_json, genome_to_json
from neatq_jax.genome.layout import (
    INNOV_UNUSED,
    KIND_BIAS,
    KIND_HIDDEN,
    KIND_INPUT,
    KIND_OUTPUT,
    KIND_UNUSED,
    Genome,
    Population,
    init_population,
    make_genome,
    num_enabled,
    num_genes,
    num_hidden,
    output_slots,
    stack,
    take,
)
from neatq_jax.genome.network import (
    activate,
    dense_weights,
    forward,
    max_iterations,
    relax,
    write_back_weights,
)
from neatq_jax.genome.params import NeatParams
from neatq_jax.genome.speciation import GeneSet, distance

__all__ = [
    "CAPACITY_LIMITS",
    "INNOV_UNUSED",
    "KIND_BIAS",
    "KIND_HIDDEN",
    "KIND_INPUT",
    "KIND_OUTPUT",
    "KIND_UNUSED",
    "EvolveResult",
    "GeneSet",
    "Genome",
    "GenomeError",
    "InnovationRecord",
    "NeatParams",
    "NeatState",
    "Population",
    "activate",
    "ask",
    "capacity_note",
    "capacity_summary",
    "dense_weights",
    "distance",
    "evolve",
    "forward",
    "genome_from_json",
    "genome_to_json",
    "init",
    "init_population",
    "make_genome",
    "max_iterations",
    "num_enabled",
    "num_genes",
    "num_hidden",
    "output_slots",
    "relax",
    "species_sizes",
    "stack",
    "take",
    "tell",
    "write_back_weights",
]

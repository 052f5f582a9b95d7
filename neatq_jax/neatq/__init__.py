"""NEAT+Q: every network learns its Q-function online by TD while it acts (SPEC §4).

The engine in named parts:

- :mod:`.params`: the static :class:`EngineConfig` and the traced :class:`Hyper`;
- :mod:`.td`: the TD rules (seed backprop, autodiff), an optax-style pair each;
- :mod:`.selection`: which individual plays next (uniform, interval estimation);
- :mod:`.lanes`: the concurrent episodes of one loop;
- :mod:`.engine`: one generation as one compiled loop, in selection groups;
- :mod:`.rollout`: frozen networks' episodes (greedy test, replays, perturbed starts);
- :mod:`.observe`: observation scaling for tasks that do not scale their own.
"""

from neatq_jax.neatq import observe
from neatq_jax.neatq.engine import (
    Counts,
    GenerationResult,
    Solution,
    apply_learned_weights,
    enabled_mask,
    epsilon_greedy,
    group_mesh,
    inherit,
    merge_groups,
    run_generation,
    run_groups,
    shape_fitness,
)
from neatq_jax.neatq.params import (
    FITNESS_SHAPES,
    SELECTIONS,
    SUCCESS_TESTS,
    TD_UPDATES,
    EngineConfig,
    Hyper,
    hyper,
    learning_rate_schedule,
)
from neatq_jax.neatq.rollout import Frozen, Outcome, frozen_outcomes, policy_rollout
from neatq_jax.neatq.td import autodiff_update, relax_unrolled, seed_update

__all__ = [
    "FITNESS_SHAPES",
    "SELECTIONS",
    "SUCCESS_TESTS",
    "TD_UPDATES",
    "Counts",
    "EngineConfig",
    "Frozen",
    "GenerationResult",
    "Hyper",
    "Outcome",
    "Solution",
    "apply_learned_weights",
    "autodiff_update",
    "enabled_mask",
    "epsilon_greedy",
    "frozen_outcomes",
    "group_mesh",
    "hyper",
    "inherit",
    "learning_rate_schedule",
    "merge_groups",
    "observe",
    "policy_rollout",
    "relax_unrolled",
    "run_generation",
    "run_groups",
    "seed_update",
    "shape_fitness",
]

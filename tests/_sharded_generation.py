"""Helper run by tests/test_neatq.py in a subprocess: one small generation to .npz.

Two selection groups; with two devices each group runs on its own device. The
groups' program runs as the trainer runs it (``run_groups``, then the merge on one
device); the .npz also counts the cross-device collectives in that program.
"""

import re
import sys

import jax
import numpy as np

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.devices import call_placed
from neatq_jax.tasks import pendulum as task

neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=8, n_max=10, c_max=24)
qp = NQ.QParams(
    selection="interval_estimation", lanes=4, episodes_per_individual=3, groups=2
)
tk = NQ.Task(
    task.reset,
    task.step_env,
    task.make_params(variant="neatq", episode_seconds=2.0),
    3,
    task.trace,
)
pop = G.init(jax.random.key(0), neat).population
mesh = NQ.group_mesh(qp.groups)
groups = (
    jax.jit(NQ.run_groups, static_argnums=(2, 3, 4, 5))
    .lower(pop, jax.random.key(1), tk, neat, qp, mesh)
    .compile()
)
collectives = re.findall(
    r"\b(all-reduce|all-gather|all-to-all|collective-permute|reduce-scatter)\b",
    groups.as_text(),
)
res = jax.jit(NQ.merge_groups)(call_placed(groups, pop, jax.random.key(1)))
np.savez(
    sys.argv[1],
    devices=jax.device_count(),
    mesh_devices=0 if mesh is None else mesh.size,
    collectives=len(collectives),
    **{k: np.asarray(v) for k, v in res._asdict().items()},
)

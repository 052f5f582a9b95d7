"""Helper run by tests/neatq/test_engine.py in a subprocess: one small generation.

Two selection groups; with two devices each group runs on its own device. The
groups' program runs as the trainer runs it (``run_groups``, then the merge on
one device); the .npz also counts the cross-device collectives in that program.
"""

import re
import sys

import jax
import numpy as np

from neatq_jax import genome as G
from neatq_jax import neatq as NQ
from neatq_jax.devices import call_placed
from neatq_jax.tasks import base
from neatq_jax.tasks import pendulum as P

neat = G.NeatParams(n_inputs=2, n_outputs=3, pop_size=8, n_max=10, c_max=24)
cfg = NQ.EngineConfig(lanes=4, episodes_per_individual=3, groups=2)
task = P.PendulumTask(P.make_params(variant="neatq", episode_seconds=2.0))
spec = base.episode_spec(task, task.params)
pop = G.init(jax.random.key(0), neat).population
mesh = NQ.group_mesh(cfg.groups)
hp = NQ.hyper()
groups = (
    jax.jit(NQ.run_groups, static_argnums=(3, 5, 6, 7, 8, 10))
    .lower(pop, jax.random.key(1), hp, task, task.params, spec, cfg, neat,
           NQ.observe.NO_SCALING, NQ.observe.initial_stats(2), mesh)
    .compile()
)
collectives = re.findall(
    r"\b(all-reduce|all-gather|all-to-all|collective-permute|reduce-scatter)\b",
    groups.as_text(),
)
out = call_placed(groups, pop, jax.random.key(1), hp, task.params,
                  NQ.observe.initial_stats(2))
res = jax.jit(NQ.merge_groups)(out)
flat = {jax.tree_util.keystr(k): np.asarray(v)
        for k, v in jax.tree_util.tree_leaves_with_path(res._asdict())}
np.savez(sys.argv[1], devices=jax.device_count(),
         mesh_devices=0 if mesh is None else mesh.size, collectives=len(collectives),
         episodes=np.asarray(res.episodes), **flat)

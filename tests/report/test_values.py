"""The value-function and policy maps hold the learner's own Q: the network's
through the engine's forward pass, the table's through its own bins."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from neatq_jax import genome as G
from neatq_jax import qtable as Q
from neatq_jax.experiments import artefacts, pendulum_neatq
from neatq_jax.neatq import rollout
from neatq_jax.report import pendulum, rundata
from neatq_jax.rundir import RunDir
from neatq_jax.tasks import pendulum as task


def test_network_value_grid_is_the_networks_own_q(run_dir):
    run = rundata.load_run(run_dir("pendulum"))
    grid = np.loadtxt(run.path / "report" / "fig4_3_value_function.csv",
                      delimiter=",", skiprows=1)
    assert grid.shape == (pendulum.GRID_POINTS ** 2, 7)
    rows = grid[np.random.default_rng(0).choice(grid.shape[0], 40, replace=False)]
    program = pendulum_neatq.EXPERIMENT.program(run.cfg, RunDir(run.path))
    genome = artefacts.genome_of(run.network, program.neat, RunDir(run.path))
    stats = artefacts.stats_of(run.network, 2)
    w, iters = G.dense_weights(genome), G.max_iterations(genome)
    zeros = jnp.zeros(len(rows), jnp.int32)
    obs = task.observation(task.EnvState(jnp.asarray(rows[:, 0], jnp.float32),
                                         jnp.asarray(rows[:, 1], jnp.float32),
                                         zeros, zeros))
    outputs = jax.vmap(lambda o: rollout._q(program.frozen, w, genome.node_kind,
                                            iters, o, stats))(obs)
    q = run.cfg["neatq"]["output_scale"] * np.asarray(outputs, np.float64)
    np.testing.assert_allclose(rows[:, 2:5], q, rtol=1e-6, atol=1e-6)  # %.8g CSV
    np.testing.assert_allclose(rows[:, 5], q.max(-1), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(rows[:, 6], q.argmax(-1))


def test_table_grid_cells_are_the_tables_own_bins(run_dir):
    run = rundata.load_run(run_dir("tabular"))
    rng = np.random.default_rng(1)
    h = float(Q.velocity_grid()[1] - Q.velocity_grid()[0])
    theta = rng.uniform(-math.pi, math.pi, 500).astype(np.float32)
    theta_dot = rng.uniform(-8 - h, 8 + h, 500).astype(np.float32)
    flat = np.asarray(Q.state_index(jnp.asarray(theta), jnp.asarray(theta_dot)))
    a_bin, v_bin = np.divmod(flat // Q.NUM_ACTIONS, Q.VELOCITY_BINS)
    for r in range(run.qtable.shape[0]):
        grid = pendulum.table_grid(run.qtable[r])
        i = np.searchsorted(grid.theta, theta, side="right") - 1
        j = np.searchsorted(grid.theta_dot, theta_dot, side="left") - 1
        np.testing.assert_array_equal(grid.q[i, j], run.qtable[r][a_bin, v_bin])
        np.testing.assert_array_equal(grid.value[i, j],
                                      run.qtable[r][a_bin, v_bin].max(-1))

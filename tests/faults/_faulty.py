"""A user task (``task = "faults._faulty:FAULTY"``) that turns some episodes
non-finite: the observation becomes NaN at step 2 of episodes whose reset draw
is below 0.25, the reward +inf in those between 0.25 and 0.5.

One action, two observations, a population of 40 (small programs, quick to
compile). There is no ``info["success"]``: ``neatq.target_return`` decides
success (0.35 passes a clean 4-step episode), and it is a traced constant, as
is the learning rate, so the solved, unsolved and overflowing runs share one
compiled generation.
"""

import jax.numpy as jnp
from _tasks import Params, State, Toy

STEPS = 4
REWARD = 0.1


class Faulty(Toy):
    """Obs [value, time / 10], reward 0.1 a step, 4 steps; poisoned as above."""

    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value)
        hit = new.time == 2
        obs = jnp.where(hit & (state.value < 0.25), jnp.nan, self.observe(new))
        poisoned = hit & (state.value >= 0.25) & (state.value < 0.5)
        reward = jnp.where(poisoned, jnp.inf, jnp.float32(REWARD))
        return obs, new, reward, jnp.bool_(False), {}


FAULTY = Faulty(Params(max_steps_in_episode=STEPS), num_actions=1)

# The config of every run of it (tests/faults/conftest.py writes it to a file).
CONFIG = """\
task = "faults._faulty:FAULTY"
seed = 0

[neat]
pop_size = 40
n_max = 8
c_max = 16
s_max = 8

[neatq]
generations = 2
episodes_per_individual = 2
selection = "uniform"
success = "online"
lamarckian = true
target_return = 100.0
"""

"""A user task for the generic report: walk along a line from 0 to 3 in at most 8
steps (the toy tasks' state and params of tests/_tasks.py).

Actions 0: left, 1: stay, 2: right; reward 1 on reaching the goal (which ends
the episode and is ``info["success"]``), else −0.1.
"""

import dataclasses

import jax.numpy as jnp
from _tasks import Params, State, Toy

GOAL = 3.0


@dataclasses.dataclass(frozen=True)
class Reach(Toy):
    observation_names = ("x", "time/10")
    action_names = ("left", "stay", "right")

    def reset_env(self, key, params):
        state = State(jnp.int32(0), jnp.float32(0.0))
        return self.observe(state), state

    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value + action.astype(jnp.float32) - 1.0)
        won = new.value == GOAL
        reward = jnp.where(won, jnp.float32(1.0), jnp.float32(-0.1))
        return self.observe(new), new, reward, won, {"success": won}


REACH = Reach(Params(max_steps_in_episode=8))

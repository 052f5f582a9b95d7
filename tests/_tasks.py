"""Toy tasks for the engine's tests, each written to the task protocol.

- :class:`Bandit`: one-step episodes; the reward is fixed per action, so with
  ε = 0 and no learning every episode of an individual returns the same value.
- :class:`Lottery`: one-step episodes whose reward is drawn at reset (so
  returns vary between an individual's episodes).
- :class:`Poisoned`: a few steps per episode; step ``at`` puts NaN into the
  observation or the reward of every ``every``-th episode (by its reset draw).
- :class:`Coin`: one step; success only if action 1 is taken.
- :class:`Countdown`: ``1 + floor(8 · value)`` steps (value drawn at reset), so
  episode lengths vary; success once action 1 is taken from step 3 on.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from neatq_jax import genome as G
from neatq_jax.tasks import base


class State(NamedTuple):
    time: jax.Array
    value: jax.Array


@base.static_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    max_steps_in_episode: int = 1
    rewards: tuple[float, ...] = (0.2, 0.55, 0.8)
    poison: str = "none"  # "obs" | "reward"
    at: int = 2


@dataclasses.dataclass(frozen=True)
class Toy(base.Task):
    """The shared parts: obs [2], ``num_actions`` actions, ``params.max_steps``."""

    params: Params = Params()
    num_actions: int = 3

    @property
    def default_params(self):
        return self.params

    def reset_env(self, key, params):
        state = State(jnp.int32(0), jax.random.uniform(key))
        return self.observe(state), state

    def observe(self, state):
        return jnp.stack([state.value, state.time.astype(jnp.float32) / 10.0])


class Bandit(Toy):
    def step_env(self, key, state, action, params):
        reward = jnp.asarray(params.rewards, jnp.float32)[action]
        new = State(state.time + 1, state.value)
        return self.observe(new), new, reward, jnp.bool_(True), {}


class Lottery(Toy):
    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value)
        return self.observe(new), new, state.value, jnp.bool_(True), {}


class Poisoned(Toy):
    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value)
        obs, reward = self.observe(new), jnp.float32(0.1)
        hit = (new.time == params.at) & (state.value < 0.5)
        if params.poison == "obs":
            obs = jnp.where(hit, jnp.nan, obs)
        if params.poison == "reward":
            reward = jnp.where(hit, jnp.inf, reward)
        return obs, new, reward, jnp.bool_(False), {}


class Coin(Toy):
    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value)
        won = action == 1
        return (self.observe(new), new, won.astype(jnp.float32), jnp.bool_(True),
                {"success": won})


class Countdown(Toy):
    def step_env(self, key, state, action, params):
        new = State(state.time + 1, state.value)
        won = (action == 1) & (new.time >= 3)
        ends = new.time >= 1 + jnp.floor(8.0 * state.value).astype(jnp.int32)
        return self.observe(new), new, state.value, ends, {"success": won}


def biased_population(neat: G.NeatParams, weights: list[float]) -> G.Population:
    """Genomes whose only enabled genes are bias → output k with ``weights[k]``:
    the greedy action is the largest weight's, whatever the observation."""
    bias, out0 = neat.n_inputs, neat.n_inputs + 1
    genes = [(k, bias, out0 + k, w, True) for k, w in enumerate(weights)]
    return G.stack([G.make_genome(neat, [], genes)] * neat.pop_size)

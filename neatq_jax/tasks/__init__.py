"""Tasks: the protocol (:mod:`.base`) and the thesis' pendulum and walker."""

from neatq_jax.tasks.base import EpisodeSpec, Task, episode_spec, transition

__all__ = ["EpisodeSpec", "Task", "episode_spec", "transition"]

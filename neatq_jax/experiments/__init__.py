"""Experiment registry: ``task = "..."`` in a config picks one of these modules.

An experiment module exposes:

- ``SCHEMA``: its config schema (see :mod:`neatq_jax.config`);
- ``validate(cfg)``: cross-field checks that raise ``ConfigError``;
- ``train(cfg, run, progress) -> dict``: runs it into a
  :class:`~neatq_jax.rundir.RunDir` and returns the summary it wrote;
- optionally ``evaluate(run) -> dict``: re-runs the evaluation of a finished run;
- optionally ``RESUMABLE = True``: then ``train`` also takes ``resume=`` and
  ``force=`` keywords and checkpoints its state (``neatq train --resume``).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import Any

from neatq_jax import config as C
from neatq_jax.genome.params import NeatParams, field_docs

TASKS: dict[str, str] = {
    "pendulum_qtable": "neatq_jax.experiments.pendulum_qtable",
    "pendulum_neatq": "neatq_jax.experiments.pendulum_neatq",
    "walker_neatq": "neatq_jax.experiments.walker_neatq",
    "xor": "neatq_jax.experiments.xor",
}


def top_fields(task: str) -> dict[str, C.Field]:
    """The top-level fields every experiment shares: ``task`` and ``seed``."""
    return {
        "task": C.choice(task, tuple(TASKS), "which experiment this config runs"),
        "seed": C.integer(0, "PRNG seed of the whole run", lo=0, hi=2**31 - 1),
    }


def checkpoint_section() -> dict[str, C.Field]:
    """The ``[checkpoint]`` section every experiment shares."""
    return {
        "every": C.integer(1, "checkpoint every N generations (or chunks)", lo=1),
        "keep": C.integer(3, "how many recent checkpoints to keep", lo=1),
    }


def module_for(task: Any) -> ModuleType:
    """Import the experiment module of ``task``; unknown names raise ConfigError."""
    if not isinstance(task, str):
        raise C.ConfigError(
            "task: missing or not a string; one of " + ", ".join(sorted(TASKS))
        )
    if task not in TASKS:
        raise C.ConfigError(
            f"task: unknown task {task!r}{C.did_you_mean(task, TASKS)}; "
            "one of " + ", ".join(sorted(TASKS))
        )
    return importlib.import_module(TASKS[task])


def load(
    path: str | Path, overrides: list[str] | None = None, seed: int | None = None
) -> tuple[C.Config, ModuleType]:
    """Read, override and validate a config file; return it with its experiment."""
    raw = C.apply_overrides(C.read_toml(path), list(overrides or []))
    if seed is not None:
        raw["seed"] = seed
    module = module_for(raw.get("task"))
    cfg = C.resolve(raw, module.SCHEMA)
    module.validate(cfg)
    return cfg, module


FIXED_SIZES = ("n_inputs", "n_outputs")  # set by the task, not the config
# Lower bounds beyond >= 0; NeatParams checks the size relations (n_max, c_max).
INT_MINIMUM = {"pop_size": 2, "n_max": 1, "c_max": 1, "s_max": 1}


def neat_section(defaults: NeatParams) -> dict[str, C.Field]:
    """A ``[neat]`` config section with one field per `NeatParams` field."""
    docs = field_docs()
    fields: dict[str, C.Field] = {}
    for name, doc in docs.items():
        if name in FIXED_SIZES:
            continue
        value = getattr(defaults, name)
        if isinstance(value, int):
            fields[name] = C.integer(value, doc, lo=INT_MINIMUM.get(name, 0))
        elif name.startswith("p_"):
            fields[name] = C.probability(value, doc)
        else:
            fields[name] = C.real(value, doc, lo=0.0)
    return fields


def neat_params(section: dict[str, Any], n_inputs: int, n_outputs: int) -> NeatParams:
    """`NeatParams` from a resolved ``[neat]`` section; bad values → ConfigError."""
    try:
        return NeatParams(n_inputs=n_inputs, n_outputs=n_outputs, **section)
    except ValueError as err:
        raise C.ConfigError(f"neat: {err}") from None

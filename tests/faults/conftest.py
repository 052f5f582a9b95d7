"""Finished runs the fault tests share, each made once per session in-process;
tests damage, resume or overwrite copies of them."""

from pathlib import Path

import jax
import pytest

from faults._common import BIG_STEPS, QTABLE_TINY, SMOKE_QTABLE, SMOKE_XOR, SOLVES
from faults._faulty import CONFIG
from neatq_jax import cli


def _train(tmp_path_factory, name: str, *argv) -> Path:
    """``neatq train ARGV --out <tmp>/run --quiet`` (pytest captures its output),
    under the tests' promotion rules (tests/conftest.py), which are part of
    JAX's compilation cache key: the tests then reuse these runs' programs."""
    out = tmp_path_factory.mktemp(name) / "run"
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        code = cli.main(["train", *map(str, argv), "--out", str(out), "--quiet"])
    assert code == 0, f"{name}: exit {code}"
    return out


@pytest.fixture(scope="session")
def toy_config(tmp_path_factory) -> Path:
    """The config of the non-finite user task (tests/faults/_faulty.py)."""
    path = tmp_path_factory.mktemp("toy") / "faulty.toml"
    path.write_text(CONFIG)
    return path


@pytest.fixture(scope="session")
def xor_run(tmp_path_factory) -> Path:
    """The XOR smoke run (5 generations; checkpoints 3, 4, 5 kept)."""
    return _train(tmp_path_factory, "xor", SMOKE_XOR)


@pytest.fixture(scope="session")
def qtable_run(tmp_path_factory) -> Path:
    """A tabular smoke run of 2 chunks of 2 episodes (2 learners)."""
    return _train(tmp_path_factory, "qtable", SMOKE_QTABLE, *QTABLE_TINY)


@pytest.fixture(scope="session")
def toy_run(tmp_path_factory, toy_config) -> Path:
    """A NEAT+Q run of the non-finite task: 2 generations, unsolved, Lamarckian,
    with a learning rate that takes learned weights far past ±8."""
    return _train(tmp_path_factory, "toy", toy_config, *BIG_STEPS)


@pytest.fixture(scope="session")
def toy_solved(tmp_path_factory, toy_config, toy_run) -> Path:
    """A NEAT+Q run of the non-finite task that solves in generation 1 (after
    toy_run, whose compiled programs it reuses)."""
    return _train(tmp_path_factory, "toy_solved", toy_config, *SOLVES)

"""Reading a run directory for a report, with every file checked.

Anything missing or malformed is a one-line :class:`~neatq_jax.config.ConfigError`
that names the file, so ``neatq report`` can print it and exit 2 before it draws
anything.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from neatq_jax import config as C
from neatq_jax import experiments
from neatq_jax import qtable as Q
from neatq_jax.tasks import pendulum as pendulum_task
from neatq_jax.tasks import walker as walker_task

# What a report draws for each task: "tabular" (ch. 3), "xor", "pendulum" (ch. 4),
# "walker" (ch. 5); any other task is NEAT+Q on a gymnax or user task: "generic".
KINDS = {"pendulum_qtable": "tabular", "xor": "xor", "pendulum_neatq": "pendulum",
         "walker_neatq": "walker"}
NEATQ_KINDS = ("pendulum", "walker", "generic")
TRACE_FIELDS = {"pendulum": pendulum_task.TRACE_FIELDS,
                "walker": walker_task.TRACE_FIELDS}
TABULAR_COLUMNS = ("learner", "t", "theta", "theta_dot", "torque")


@dataclasses.dataclass
class Trace:
    """One recorded episode: ``columns`` maps each CSV column to its values ``[T]``."""

    key: str  # "solving" or "greedy"
    file: str  # the CSV it came from
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def steps(self) -> int:
        """Rows (decision steps) of the episode."""
        return int(self.columns["t"].size)


@dataclasses.dataclass
class Run:
    """Everything a report reads from one run directory."""

    path: Path
    task: str
    kind: str
    cfg: dict[str, Any]  # resolved (built-in tasks) or as written (others)
    summary: dict[str, Any]
    metrics: list[dict[str, Any]]
    network: dict[str, Any] | None = None  # solution.json (NEAT, NEAT+Q)
    traces: list[Trace] = dataclasses.field(default_factory=list)  # NEAT+Q episodes
    qtable: np.ndarray | None = None  # tabular: [R, 60, 61, 3]
    learner_traces: list[Trace] = dataclasses.field(default_factory=list)
    label: str = ""

    @property
    def seed(self) -> Any:
        """The run's seed (config.toml)."""
        return self.cfg.get("seed")


def read_json(path: Path) -> Any:
    """A JSON file, or a one-line error."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise C.ConfigError(f"{path.parent}: no {path.name} (did the run "
                            "finish?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise C.ConfigError(f"{path}: unreadable ({_first_line(err)})") from None


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The records of ``metrics.jsonl``, one JSON object per line."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise C.ConfigError(f"{path.parent}: no metrics.jsonl") from None
    except (OSError, UnicodeDecodeError) as err:
        raise C.ConfigError(f"{path}: unreadable ({_first_line(err)})") from None
    records = []
    for i, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            raise C.ConfigError(f"{path}: line {i} is not JSON") from None
        if not isinstance(record, dict):
            raise C.ConfigError(f"{path}: line {i} is not a JSON object")
        records.append(record)
    if not records:
        raise C.ConfigError(f"{path}: empty (the run recorded no step)")
    return records


def read_csv(path: Path, expected: tuple[str, ...] | None = None
             ) -> dict[str, np.ndarray]:
    """A numeric CSV with a header as ``{column: values [T]}``; ``expected`` are
    the columns it must have, in order."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise C.ConfigError(f"{path.parent}: no {path.name}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise C.ConfigError(f"{path}: unreadable ({_first_line(err)})") from None
    header = text.split("\n", 1)[0].strip().split(",")
    if expected is not None and tuple(header) != tuple(expected):
        raise C.ConfigError(f"{path}: columns {','.join(header)}; expected "
                            f"{','.join(expected)}")
    try:
        data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2,
                          dtype=np.float64)
    except ValueError as err:
        raise C.ConfigError(f"{path}: not a numeric table ({_first_line(err)})"
                            ) from None
    if data.shape[0] == 0:
        raise C.ConfigError(f"{path}: no rows")
    if data.shape[1] != len(header):
        raise C.ConfigError(f"{path}: {data.shape[1]} values per row for "
                            f"{len(header)} columns")
    return {name: data[:, i] for i, name in enumerate(header)}


def _first_line(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__


def _config(path: Path) -> tuple[str, dict[str, Any]]:
    """The run's task and config: resolved and validated for built-in tasks."""
    cfg_path = path / "config.toml"
    raw = C.read_toml(cfg_path)
    task = raw.get("task")
    if not isinstance(task, str) or not task:
        raise C.ConfigError(f"{cfg_path}: no task")
    if task not in KINDS:
        return task, raw  # a gymnax or user task: its module may not import here
    try:
        cfg, _ = experiments.load(cfg_path)
    except C.ConfigError as err:
        raise C.ConfigError(f"{cfg_path}: {err}") from None
    return task, cfg


def load_run(path: str | Path) -> Run:
    """Read and check one run directory (see the module docstring)."""
    path = Path(path)
    if not path.is_dir():
        raise C.ConfigError(f"{path}: not a directory")
    if not (path / "config.toml").is_file():
        raise C.ConfigError(f"{path}: not a run directory (no config.toml)")
    task, cfg = _config(path)
    summary = read_json(path / "summary.json")
    if not isinstance(summary, dict):
        raise C.ConfigError(f"{path / 'summary.json'}: not a JSON object")
    if summary.get("task") != task:
        raise C.ConfigError(f"{path / 'summary.json'}: is for task "
                            f"{summary.get('task')!r}, config.toml for {task!r}")
    kind = KINDS.get(task, "generic")
    run = Run(path, task, kind, cfg, summary, read_metrics(path / "metrics.jsonl"))
    if kind == "tabular":
        _load_tabular(run)
    else:
        run.network = _load_network(path)
    if kind in NEATQ_KINDS:
        _load_episodes(run)
    return run


def _load_network(path: Path) -> dict[str, Any]:
    """``solution.json`` as a dict (its genes are checked where it is drawn)."""
    data = read_json(path / "solution.json")
    if not isinstance(data, dict):
        raise C.ConfigError(f"{path / 'solution.json'}: not a JSON object")
    return data


def _episode_columns(run: Run) -> tuple[str, ...] | None:
    fields = TRACE_FIELDS.get(run.kind)
    return None if fields is None else ("t", *fields, "action", "reward")


def _load_episodes(run: Run) -> None:
    """The solving episode (solved runs) and the frozen greedy one."""
    expected = _episode_columns(run)
    names = (["solving"] if run.summary.get("solved") else []) + ["greedy"]
    for key in names:
        file = "solving_episode.csv" if key == "solving" else "trajectory.csv"
        columns = read_csv(run.path / file, expected)
        if expected is None and (list(columns)[:1] != ["t"]
                                 or list(columns)[-2:] != ["action", "reward"]):
            raise C.ConfigError(f"{run.path / file}: columns must be t, the task's "
                                "fields, action, reward")
        run.traces.append(Trace(key, file, columns))


def _load_tabular(run: Run) -> None:
    """``qtable.npy`` [R, 60, 61, 3] and each learner's greedy rollout."""
    learners = run.cfg["qlearning"]["num_learners"]
    shape = (learners, Q.ANGLE_BINS, Q.VELOCITY_BINS, Q.NUM_ACTIONS)
    path = run.path / "qtable.npy"
    try:
        table = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise C.ConfigError(f"{run.path}: no qtable.npy") from None
    except (OSError, ValueError, EOFError) as err:
        raise C.ConfigError(f"{path}: unreadable ({_first_line(err)})") from None
    if table.shape != shape or table.dtype != np.float32:
        raise C.ConfigError(f"{path}: holds {table.dtype} {list(table.shape)}, "
                            f"expected float32 {list(shape)}")
    run.qtable = table
    columns = read_csv(run.path / "trajectory.csv", TABULAR_COLUMNS)
    for r in range(learners):
        rows = columns["learner"] == r
        if not rows.any():
            raise C.ConfigError(f"{run.path / 'trajectory.csv'}: no rows of "
                                f"learner {r}")
        run.learner_traces.append(Trace(
            f"learner {r}", "trajectory.csv", {k: v[rows] for k, v in columns.items()}))
    if not isinstance(run.summary.get("per_learner"), list) or len(
            run.summary["per_learner"]) != learners:
        raise C.ConfigError(f"{run.path / 'summary.json'}: per_learner must list "
                            f"{learners} learners")

"""``neatq train`` on the XOR smoke config: run directory, summary, metrics, errors."""

import json
from pathlib import Path

from neatq_jax import cli, experiments

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke_xor.toml"

SUMMARY_KEYS = {
    "solved", "generation_solved", "evaluations", "hidden_nodes",
    "enabled_connections", "wall_time_s",
}  # fmt: skip
METRIC_KEYS = {
    "generation", "best_fitness", "mean_fitness", "species", "threshold",
    "mean_hidden_nodes", "mean_enabled_connections", "skipped_add_node",
    "skipped_add_connection",
}  # fmt: skip


def test_xor_is_registered():
    """``task = "xor"`` resolves to the XOR experiment module."""
    assert experiments.BUILTIN.get("xor") == "neatq_jax.experiments.xor"
    assert experiments.experiment_for("xor").name == "xor"


def test_smoke_run_writes_run_dir(tmp_path, capsys):
    """The smoke config runs end to end and `neatq evaluate` reproduces it."""
    out = tmp_path / "run"
    assert cli.main(["train", str(SMOKE), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary) and summary["task"] == "xor"
    lines = (out / "metrics.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert len(records) == summary["generations_run"]
    assert [r["generation"] for r in records] == list(range(1, len(records) + 1))
    assert all(METRIC_KEYS <= set(r) for r in records)
    assert summary["evaluations"] == summary["generations_run"] * summary["pop_size"]
    assert (summary["generation_solved"] is None) == (not summary["solved"])
    capsys.readouterr()
    assert cli.main(["evaluate", str(out)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["solved"] == summary["solved"]
    assert abs(again["fitness"] - summary["fitness"]) < 1e-5


def test_bad_neat_section_is_one_line_error(tmp_path, capsys):
    """An inconsistent [neat] section exits 2 with one line naming the problem."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text('task = "xor"\n[neat]\nc_max = 2\n')
    assert cli.main(["train", str(cfg), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("neatq: error: neat:") and err.count("\n") == 1
    assert "c_max" in err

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


def test_full_species_slots_are_counted_and_reported(tmp_path, capsys):
    """With one species slot and a low threshold, genomes that would found a species
    join the closest one: each generation counts them, the summary totals them
    over a resume too, and `neatq train` says so in one line naming neat.s_max."""
    out = tmp_path / "run"
    tight = ["--set", "neat.s_max=1", "--set", "neat.threshold=0.3", "--no-report"]
    assert cli.main(["train", str(SMOKE), "--out", str(out), *tight,
                     "--set", "xor.generations=2"]) == 0
    assert cli.main(["train", "--resume", str(out), "--force", "--no-report",
                     "--set", "xor.generations=3"]) == 0
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    per_generation = [r["species_overflow"] for r in records]
    assert len(per_generation) == 3 and sum(per_generation) > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["capacity"]["species_overflow"] == {
        "limit": 1, "generations": sum(c > 0 for c in per_generation),
        "count": sum(per_generation)}
    notes = [x for x in capsys.readouterr().err.splitlines() if "padded sizes" in x]
    assert len(notes) == 2  # one per finished session
    assert "neat.s_max = 1" in notes[-1]
    assert f"({sum(per_generation)} genomes" in notes[-1]
    assert "neat.n_max" not in notes[-1]  # only the sizes that bound


def test_default_smoke_run_is_not_bound(tmp_path, capsys):
    """The smoke config's sizes never bind: its summary counts nothing and no note."""
    out = tmp_path / "run"
    assert cli.main(["train", str(SMOKE), "--out", str(out), "--no-report"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert all(c["count"] == 0 for c in summary["capacity"].values())
    assert summary["capacity"]["skipped_add_node"]["limit"] == 8
    assert "padded sizes" not in capsys.readouterr().err

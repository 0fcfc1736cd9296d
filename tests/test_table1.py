"""Table I reproduction: the command writes its files; the winning-rate arithmetic is right."""

import csv

import numpy as np

from vcskill.cli import main
from vcskill.experiments.table1 import winning_rates


def test_winning_rates_split_ties_and_sum_to_one():
    errors = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 1.0], [0.5, 0.5, 0.5], [3.0, 2.0, 1.0]])
    rates = winning_rates(errors)
    np.testing.assert_allclose(rates, [(1 + 1 / 3) / 4, (0.5 + 1 / 3) / 4, (0.5 + 1 / 3 + 1) / 4])
    assert abs(rates.sum() - 1) < 1e-12


def test_reproduce_table1_writes_files(tmp_path, capsys):
    assert main(["reproduce", "table1", "--tuples", "200", "--out", str(tmp_path)]) == 0
    for name in ("table1.csv", "table1.md", "table1_errors.png", "table1_ablation.csv", "table1_errors.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader((tmp_path / "table1.csv").open()))
    assert [r["model"] for r in rows][:5] == ["Prior", "Linear", "Average", "Kalman filter", "50/50 average"]
    wins = [float(r["winning_rate"]) for r in rows[:4]]
    assert abs(sum(wins) - 1) < 1e-9
    assert all(float(r["mean_error"]) > 0 for r in rows)
    assert "0.1513" in (tmp_path / "table1.md").read_text()  # the paper's KLMF row stands beside ours
    ablation = list(csv.DictReader((tmp_path / "table1_ablation.csv").open()))
    grid = {(n, e) for n in (3, 5, 10, 20) for e in (0.9, 0.99, 1.0)}
    assert {(int(r["n"]), float(r["eta"])) for r in ablation} == grid


def test_reproduce_rejects_bad_tuples(capsys):
    assert main(["reproduce", "table1", "--tuples", "3"]) == 2
    assert "--tuples" in capsys.readouterr().err


def test_a_task_the_paper_has_no_table_of_gets_no_paper_numbers():
    """The paper's Table I is planar: a 3D table leaves its paper columns empty, a planar one fills them."""
    import numpy as np

    from vcskill.experiments.table1 import PAPER_MODELS, markdown_table, summarize

    errors = np.random.default_rng(0).random((20, len(PAPER_MODELS)))
    names = list(PAPER_MODELS)
    assert "0.1513" in markdown_table(summarize(errors, names), "planar")
    spatial = summarize(errors, names, {})
    assert all(r["paper_mean_error"] is None for r in spatial) and "0.1513" not in markdown_table(spatial, "3D")


def test_table2_puts_the_papers_planar_rows_only_beside_a_planar_task(tmp_path):
    """The paper's Table II is planar: a 3D table has our rows only."""
    from vcskill.experiments import analysis

    runs = {"mge": [{"table2": [{"angle_deg": a, "offset_mm": 0.1 * a, "success": abs(a) < 3}
                               for a in (0.0, 1.0, -1.0, 3.0, -3.0)]}]}
    planar = analysis.table2(runs, tmp_path, paper=True)
    spatial = analysis.table2(runs, tmp_path, paper=False)
    assert any(r["kind"] == "paper" for r in planar["rows"]) and "(paper)" in planar["markdown"]
    assert [r["kind"] for r in spatial["rows"]] == ["learned"] and "(paper)" not in spatial["markdown"]
    assert spatial["rows"][0]["1°"] == 1.0 and spatial["rows"][0]["3°"] == 0.0

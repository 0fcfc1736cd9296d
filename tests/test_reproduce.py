"""`vcskill reproduce`: the quick reproduction writes every file, resumes without recomputing,
the Ray backend equals the process pool, bad --methods / --angles are clear errors."""

import json
import os

import pytest

from vcskill.cli import main
from vcskill.experiments.sweep import Job, cached, run_sweep

EXPECTED = [
    "table1.csv", "table1.md", "table1_errors.png", "table1_ablation.csv",
    "fig4.png", "fig4.md", "fig4_summary.csv", "fig4_curves.csv",
    "table2.png", "table2.md", "table2.csv",
    "fig5.png", "fig5.md", "fig5_summary.csv", "fig5_events.csv", "timing_all.json",
]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick")
    assert main(["reproduce", "all", "--quick", "--workers", "2", "--out", str(out)]) == 0
    return out


def test_quick_reproduction_writes_every_file(quick):
    for name in EXPECTED:
        assert (quick / name).stat().st_size > 0, name
    table2 = (quick / "table2.md").read_text()
    assert "DDPG-MGE (paper)" in table2 and "recovery heuristic" in table2
    summary = (quick / "fig4_summary.csv").read_text().splitlines()
    assert len(summary) == 3  # header + DDPG + DDPG-MGE
    runs = sorted(p.parent.name for p in (quick / "runs").glob("*/*/result.json"))
    assert runs.count("seed-0") == 2 and runs.count("seed-1") == 2  # 2 methods × 2 runs


def test_interrupted_sweep_resumes_without_recomputing(quick):
    done = quick / "runs" / "ddpg" / "seed-0" / "result.json"
    keep = quick / "runs" / "mge" / "seed-1" / "result.json"
    before = keep.stat().st_mtime_ns
    done.unlink()  # as if the sweep had been killed before this run finished
    assert main(["reproduce", "fig4", "--quick", "--workers", "1", "--out", str(quick)]) == 0
    assert done.exists()
    assert keep.stat().st_mtime_ns == before


def test_ray_backend_equals_the_process_pool(tmp_path):
    pytest.importorskip("ray")
    import ray

    jobs = [Job(f"rollout/seed-{s}", "vcskill.experiments.sweep:rollout_job", {"seed": s, "steps": 15})
            for s in range(2)]
    pool = run_sweep(jobs, tmp_path / "pool", workers=2, show_progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = run_sweep(jobs, tmp_path / "ray", ray_address="local", show_progress=False)
    finally:
        ray.shutdown()
    for key in pool:
        a, b = pool[key]["result"], on_ray[key]["result"]
        assert a["return"] == b["return"] and a["final_obs"] == b["final_obs"]
        assert b["pid"] != os.getpid()  # it really ran in a Ray worker
    assert json.loads((tmp_path / "ray" / "rollout" / "seed-1" / "result.json").read_text())["status"] == "done"


@pytest.mark.parametrize("flag, value, message", [
    ("--methods", "ddpg,bogus", "--methods"),
    ("--methods", "mge,mge", "twice"),
    ("--angles", "9:0", "--angles"),
    ("--angles", "0,20", "--angles"),
    ("--pairs", "0", "--pairs"),
])
def test_bad_methods_or_angles_are_clear_errors(tmp_path, capsys, flag, value, message):
    assert main(["reproduce", "table2", flag, value, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing was started


def test_a_training_job_with_new_parameters_is_not_served_from_the_old_run(tmp_path):
    job = {"method": "ddpg", "seed": 0, "episodes": 2, "eval_every": 0, "angles": [0.0]}
    first = run_sweep([Job("ddpg/seed-0", "vcskill.experiments.learning:training_job", job)], tmp_path,
                      workers=1, show_progress=False)["ddpg/seed-0"]
    longer = run_sweep([Job("ddpg/seed-0", "vcskill.experiments.learning:training_job", {**job, "episodes": 3})],
                       tmp_path, workers=1, show_progress=False)["ddpg/seed-0"]
    assert len(first["result"]["returns"]) == 2 and len(longer["result"]["returns"]) == 3
    # extending continues the same run: its first two episodes are the ones already trained
    assert longer["result"]["returns"][:2] == first["result"]["returns"]
    shorter = run_sweep([Job("ddpg/seed-0", "vcskill.experiments.learning:training_job", {**job, "episodes": 1})],
                        tmp_path, workers=1, show_progress=False)["ddpg/seed-0"]
    assert len(shorter["result"]["returns"]) == 1


def test_a_run_trained_with_another_recipe_is_trained_again(tmp_path):
    """Same parameters, but the cached run's saved recipe is not what the code would train now (a default
    changed since): the sweep trains it again instead of serving the old result."""
    job = Job("ddpg/seed-0", "vcskill.experiments.learning:training_job",
              {"method": "ddpg", "seed": 0, "episodes": 1, "eval_every": 0, "angles": [0.0]})
    run_sweep([job], tmp_path, workers=1, show_progress=False)
    config = tmp_path / "ddpg" / "seed-0" / "run" / "config.toml"
    today = config.read_text()
    assert cached(job, tmp_path) is not None
    config.write_text(today.replace("plateau_patience = 0", "plateau_patience = 5"))
    assert cached(job, tmp_path) is not None  # without evaluations no freeze acts: the same run
    config.write_text(today.replace("actor_noise_scale = 0.5", "actor_noise_scale = 0.7"))
    assert cached(job, tmp_path) is None
    run_sweep([job], tmp_path, workers=1, show_progress=False)
    assert config.read_text() == today and cached(job, tmp_path) is not None

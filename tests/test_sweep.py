"""The sweep runner: caching, resume after a kill, failures recorded, process pool = serial."""

import json

import pytest

from vcskill.experiments.sweep import Job, run_sweep


def square_job(params, out_dir):
    """A deterministic toy job: writes a file and returns x²."""
    (out_dir / "artifact.txt").write_text(str(params["x"]))
    if params.get("fail"):
        raise RuntimeError("asked to fail")
    return {"y": params["x"] ** 2}


def _jobs(n, **extra):
    return [Job(key=f"toy/x-{i}", fn="tests.test_sweep:square_job", params={"x": i, **extra}) for i in range(n)]


def test_serial_and_pool_agree_and_cache(tmp_path):
    serial = run_sweep(_jobs(4), tmp_path / "a", workers=1, show_progress=False)
    pool = run_sweep(_jobs(4), tmp_path / "b", workers=2, show_progress=False)
    assert [r["result"]["y"] for r in serial.values()] == [0, 1, 4, 9]
    assert {k: r["result"] for k, r in serial.items()} == {k: r["result"] for k, r in pool.items()}
    # a second run finds everything cached: it must not call the job again
    marker = tmp_path / "a" / "toy" / "x-2" / "artifact.txt"
    marker.unlink()
    again = run_sweep(_jobs(4), tmp_path / "a", workers=1, show_progress=False)
    assert again == serial and not marker.exists()


def test_resume_after_interruption_recomputes_only_missing(tmp_path):
    run_sweep(_jobs(4), tmp_path, workers=1, show_progress=False)
    # simulate a sweep killed before jobs 1 and 3 finished
    for i in (1, 3):
        (tmp_path / "toy" / f"x-{i}" / "result.json").unlink()
        (tmp_path / "toy" / f"x-{i}" / "artifact.txt").unlink()
    (tmp_path / "toy" / "x-0" / "artifact.txt").unlink()
    run_sweep(_jobs(4), tmp_path, workers=1, show_progress=False)
    assert (tmp_path / "toy" / "x-1" / "artifact.txt").exists()
    assert (tmp_path / "toy" / "x-3" / "artifact.txt").exists()
    assert not (tmp_path / "toy" / "x-0" / "artifact.txt").exists()  # cached, not recomputed


def test_changed_params_are_recomputed(tmp_path):
    run_sweep(_jobs(2), tmp_path, workers=1, show_progress=False)
    records = run_sweep(_jobs(2, scale=2), tmp_path, workers=1, show_progress=False)
    assert all(r["params"]["scale"] == 2 for r in records.values())


def test_failed_job_is_recorded_and_others_finish(tmp_path):
    jobs = _jobs(2) + [Job("toy/bad", "tests.test_sweep:square_job", {"x": 5, "fail": True})]
    records = run_sweep(jobs, tmp_path, workers=1, show_progress=False)
    assert records["toy/bad"]["status"] == "failed" and "asked to fail" in records["toy/bad"]["error"]
    assert records["toy/x-1"]["result"] == {"y": 1}
    assert json.loads((tmp_path / "toy" / "bad" / "failed.json").read_text())["status"] == "failed"


def test_duplicate_keys_rejected(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        run_sweep(_jobs(2) + _jobs(1), tmp_path, show_progress=False)

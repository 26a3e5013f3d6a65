"""Sweeps resume without re-running finished jobs, locally and on a local Ray instance."""

import json
import pathlib

import pytest

from diagrams.experiments.sweep import RESULT_FILE, WORK_DIR, job_id, run_sweep


def _jobs(*payloads):
    return [
        {"name": f"dump{i}", "function": "json:dumps", "kwargs": {"obj": p, "sort_keys": True}}
        for i, p in enumerate(payloads)
    ]


def _started(sweep_dir, job):
    return json.loads((sweep_dir / job_id(job) / RESULT_FILE).read_text())["timings"]["started_unix"]


def test_local_sweep_skips_finished_jobs(tmp_path):
    first, second = _jobs({"a": 1}, {"b": 2})
    results = run_sweep([first], tmp_path)
    assert results[job_id(first)]["value"] == '{"a": 1}'
    before = _started(tmp_path, first)
    ran = []
    results = run_sweep([first, second], tmp_path, on_result=lambda identifier, record: ran.append(identifier))
    assert ran == [job_id(second)]
    assert _started(tmp_path, first) == before
    assert results[job_id(second)]["value"] == '{"b": 2}'
    config = json.loads((tmp_path / job_id(second) / "config.json").read_text())
    assert config["job"] == second and config["versions"]["python"]


def test_bad_job_is_refused_with_its_name(tmp_path):
    with pytest.raises(ValueError, match="function"):
        run_sweep([{"name": "x", "kwargs": {}}], tmp_path)
    with pytest.raises(ValueError, match="module:function"):
        run_sweep([{"name": "x", "function": "json.dumps"}], tmp_path)


def test_ray_sweep_resumes(tmp_path):
    ray = pytest.importorskip("ray")
    first, second = _jobs([1, 2], [3])
    try:
        run_sweep([first], tmp_path, workers=2, ray_address="local")
        before = _started(tmp_path, first)
        ran = []
        results = run_sweep(
            [first, second],
            tmp_path,
            workers=2,
            ray_address="local",
            on_result=lambda identifier, record: ran.append(identifier),
        )
    finally:
        ray.shutdown()
    assert ran == [job_id(second)]
    assert _started(tmp_path, first) == before
    assert results[job_id(second)]["value"] == "[3]"


def test_a_corrupt_record_is_reported_and_its_job_runs_again(tmp_path, capsys):
    (job,) = _jobs({"a": 1})
    run_sweep([job], tmp_path)
    (tmp_path / job_id(job) / RESULT_FILE).write_text('{"value": "trunc')
    ran = []
    results = run_sweep([job], tmp_path, on_result=lambda identifier, record: ran.append(identifier))
    assert ran == [job_id(job)] and results[job_id(job)]["value"] == '{"a": 1}'
    assert "corrupt result" in capsys.readouterr().err
    assert (tmp_path / job_id(job) / (RESULT_FILE + ".corrupt")).exists()


def test_a_moved_sweep_folder_resumes_and_a_second_sweep_is_locked_out(tmp_path):
    import os

    (job,) = _jobs({"a": 1})
    run_sweep([job], tmp_path / "first")
    os.rename(tmp_path / "first", tmp_path / "moved")
    ran = []
    run_sweep([job], tmp_path / "moved", on_result=lambda identifier, record: ran.append(identifier))
    assert ran == [], "job ids do not depend on the folder"
    (tmp_path / "moved" / "sweep.lock").write_text(str(os.getppid()))  # a live process holds the folder
    with pytest.raises(RuntimeError, match=r"in use by another sweep \(pid"):
        run_sweep([job], tmp_path / "moved")
    (tmp_path / "moved" / "sweep.lock").write_text("999999999")  # its owner is gone: taken over
    run_sweep([job], tmp_path / "moved")
    assert not (tmp_path / "moved" / "sweep.lock").exists()


def test_written_files_follow_the_users_umask(tmp_path):
    import os

    from diagrams.experiments.plots import plot_learning_curves
    from diagrams.files import write_text_atomic

    previous = os.umask(0o022)
    try:
        text = write_text_atomic(tmp_path / "table.md", "x\n")
        figure = plot_learning_curves({"a": [[0.0, 1.0]]}, tmp_path / "curve.png", "t")
    finally:
        os.umask(previous)
    for path in (text, figure):
        assert (path.stat().st_mode & 0o777) == 0o644, path


def test_paths_inside_the_run_folder_follow_it_when_it_moves(tmp_path):
    import os

    first = tmp_path / "first"
    job = {"name": "p", "function": "os.path:abspath", "kwargs": {"path": str(first / "checkpoints" / "m.pt")}}
    run_sweep([job], first / "runs", root=first)
    os.rename(first, tmp_path / "moved")
    moved = tmp_path / "moved"
    job = {"name": "p", "function": "os.path:abspath", "kwargs": {"path": str(moved / "checkpoints" / "m.pt")}}
    assert job_id(job, moved) == job_id({**job, "kwargs": {"path": str(first / "checkpoints" / "m.pt")}}, first)
    ran = []
    results = run_sweep([job], moved / "runs", root=moved, on_result=lambda identifier, record: ran.append(identifier))
    assert ran == [], "the moved folder's finished job is not run again"
    assert results[job_id(job, moved)]["value"] == str(moved / "checkpoints" / "m.pt")
    outside = {"name": "p", "function": "os.path:abspath", "kwargs": {"path": "/elsewhere/m.pt"}}
    assert job_id(outside, first) == job_id(outside, moved) != job_id(job, moved)


def count_attempts(needed: int, work_dir: str, output_dir: str) -> int:
    """A job that fails until its `needed`-th attempt, counting attempts in its work folder (a stand-in for
    a long run that is interrupted and resumes from what it kept there); it leaves a file in its run folder."""
    pathlib.Path(output_dir, "left.txt").write_text("kept")
    counter = pathlib.Path(work_dir) / "attempts"
    counter.parent.mkdir(parents=True, exist_ok=True)
    attempts = int(counter.read_text()) + 1 if counter.exists() else 1
    counter.write_text(str(attempts))
    if attempts < needed:
        raise RuntimeError(f"attempt {attempts} of {needed}: interrupted")
    return attempts


def test_a_job_keeps_its_work_folder_until_it_finishes_and_its_id_ignores_it(tmp_path):
    job = {"name": "resumable", "function": f"{__name__}:count_attempts", "kwargs": {"needed": 2}}
    with pytest.raises(RuntimeError, match="attempt 1 of 2"):
        run_sweep([job], tmp_path)
    work = tmp_path / job_id(job) / WORK_DIR
    assert (work / "attempts").read_text() == "1"
    results = run_sweep([job], tmp_path)
    assert results[job_id(job)]["value"] == 2  # the second attempt went on from the first one's count
    assert results[job_id(job)]["job"] == job  # the work folder is given, not part of the definition
    assert not work.exists()
    assert (tmp_path / job_id(job) / "left.txt").read_text() == "kept"  # the run folder's files stay

"""Sweeps of independent runs: local processes by default, a Ray cluster on request, resumable.

A job is a JSON-serialisable dict naming a function (`"module:function"`) and its keyword arguments.
Each job owns a run folder `<sweep>/<job id>/` holding `config.json` (the job, seed, versions) and, once
finished, `result.json` (the function's return value and timings). A sweep skips every job whose
`result.json` exists, so an interrupted sweep resumes where it stopped. All files are written atomically
(`diagrams.files`).

A job function that takes a `work_dir` keyword is given ``<run folder>/work/``, a folder for what it keeps
while it runs (a long run's resumable state), so a job stopped half-way can go on from there when the sweep
is run again; it is deleted once the job's `result.json` is written. One that takes `output_dir` is given the
run folder itself, for files it leaves beside its result (a learner's final policy). Neither is part of the
job's definition: the id does not change.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import importlib
import inspect
import json
import os
import pathlib
import platform
import shutil
import sys
import time
from importlib import metadata

from diagrams.files import ROOT_MARK, rebase_paths, write_json_atomic
from dvrk_drake.validation import parse_json, read_text_bounded

RESULT_FILE = "result.json"
CONFIG_FILE = "config.json"
WORK_DIR = "work"


def versions() -> dict:
    found = {"python": platform.python_version()}
    for name in ("dvrk-sf", "drake", "torch", "pin", "numpy", "gymnasium"):
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def job_id(job: dict, root=None) -> str:
    """Readable and unique: the job's `name` (if any) plus a hash of its full definition. Paths inside `root`
    (the run folder) are hashed relative to it, so a moved run folder keeps its job ids."""
    definition = job if root is None else rebase_paths(job, str(pathlib.Path(root)), ROOT_MARK)
    digest = hashlib.sha1(json.dumps(definition, sort_keys=True).encode()).hexdigest()[:10]
    name = str(job.get("name", "job")).replace("/", "-").replace(" ", "_")
    return f"{name}-{digest}"


def _resolve(target: str):
    module_name, _, function_name = target.partition(":")
    if not function_name:
        raise ValueError(f"job 'function': expected 'module:function', got {target!r}")
    return getattr(importlib.import_module(module_name), function_name)


def execute_job(job: dict, run_dir: str, root: str | None = None) -> dict:
    """Run one job in this process and write its run folder; returns the result record (which keeps `root`,
    the run folder its paths were made in, so they can follow the folder when it moves)."""
    folder = pathlib.Path(run_dir)
    write_json_atomic(folder / CONFIG_FILE, {"job": job, "versions": versions(), "host": platform.node()})
    started = time.time()
    clock = time.perf_counter()
    function = _resolve(job["function"])
    kwargs = dict(job.get("kwargs", {}))
    parameters = inspect.signature(function).parameters
    if "work_dir" in parameters:
        kwargs["work_dir"] = str(folder / WORK_DIR)
    if "output_dir" in parameters:
        kwargs["output_dir"] = str(folder)
    value = function(**kwargs)
    record = {
        "job": job,
        "value": value,
        "timings": {"started_unix": started, "wall_seconds": time.perf_counter() - clock},
        "root": root,
    }
    write_json_atomic(folder / RESULT_FILE, record)
    shutil.rmtree(folder / WORK_DIR, ignore_errors=True)
    return record


RESULT_BYTES = 1 << 28  # a job's record: per-episode curves of a long run are a few MB
RESULT_DEPTH = 200


def load_result(run_dir, root=None) -> dict | None:
    """The job's result record, or None when it has none yet. A corrupt record (not JSON, or not a record)
    is reported on stderr and moved aside to ``result.json.corrupt``, so the job runs again. Paths in a
    record made under another run folder (it moved) are moved onto `root`."""
    path = pathlib.Path(run_dir) / RESULT_FILE
    if not path.exists():
        return None
    try:
        # Bounded, one key once, no nesting past what json's recursion survives (NaN as json.dumps writes it).
        text = read_text_bounded(path, "result", RESULT_BYTES)
        record = parse_json(text, str(path), max_depth=RESULT_DEPTH, allow_nan=True)
        if not isinstance(record, dict) or "value" not in record:
            raise ValueError("not a result record (an object with 'value')")
        made_in = record.get("root")
        if root is not None and made_in and made_in != str(root):
            record = rebase_paths(record, made_in, str(root))
        return record
    except (ValueError, UnicodeDecodeError) as error:
        aside = path.with_name(RESULT_FILE + ".corrupt")
        os.replace(path, aside)
        print(f"sweep: {path}: corrupt result ({error}); moved to {aside.name}, the job runs again", file=sys.stderr)
        return None


class SweepLock:
    """``<sweep_dir>/sweep.lock`` holding the owner's pid, so two sweeps never write one folder; a lock
    whose process is gone (killed) is taken over."""

    def __init__(self, sweep_dir):
        self.path = pathlib.Path(sweep_dir) / "sweep.lock"

    def __enter__(self):
        for _ in range(2):
            try:
                handle = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                if not self.path.is_file():
                    raise RuntimeError(
                        f"sweep lock {self.path}: expected a file holding a pid, got a folder or special file; "
                        "remove it if no sweep is running"
                    ) from None
                owner = read_text_bounded(self.path, "sweep lock", 64).strip()
                if owner.isdigit() and _alive(int(owner)):
                    raise RuntimeError(
                        f"sweep folder {self.path.parent} is in use by another sweep (pid {owner}, "
                        f"{self.path}); wait for it or use another folder"
                    ) from None
                self.path.unlink(missing_ok=True)  # its owner died: take over
                continue
            os.write(handle, str(os.getpid()).encode())
            os.close(handle)
            return self
        raise RuntimeError(f"cannot take the sweep lock {self.path}")

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run_sweep(
    jobs: list[dict],
    sweep_dir,
    workers: int = 1,
    ray_address: str | None = None,
    on_result=None,
    root=None,
    after: dict | None = None,
) -> dict:
    """Run `jobs` (skipping finished ones) and return {job_id(job, root): result record}.

    `after` maps a job's index in `jobs` to the indices of the jobs it needs finished first; jobs start in
    list order as soon as what they need is done and a worker is free, so put the longest first.

    `root` is the run folder the jobs' paths live in (default `sweep_dir`): ids and stored results are
    relative to it, so the whole folder can be moved and resumed.

    `workers` > 1 uses a local process pool; `ray_address` ('auto' or 'host:port', or 'local' for an
    in-process Ray instance) runs the same jobs as Ray tasks instead.
    """
    sweep_dir = pathlib.Path(sweep_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    after = {int(k): [int(i) for i in v] for k, v in (after or {}).items()}
    for index, needs in after.items():
        if not 0 <= index < len(jobs) or any(not 0 <= i < len(jobs) or i == index for i in needs):
            raise ValueError(f"after: job {index} needs {needs}; expected indices of other jobs in 0..{len(jobs) - 1}")
    with SweepLock(sweep_dir):
        return _run_sweep(jobs, sweep_dir, workers, ray_address, on_result, str(root or sweep_dir), after)


def _run_sweep(jobs, sweep_dir, workers, ray_address, on_result, root, after) -> dict:
    results, pending = {}, []
    identifiers = []
    for job in jobs:
        if "function" not in job:
            raise ValueError(f"job {job!r}: missing 'function' (expected 'module:function')")
        identifier = job_id(job, root)
        identifiers.append(identifier)
        existing = load_result(sweep_dir / identifier, root)
        if existing is not None:
            results[identifier] = existing
        else:
            pending.append((identifier, job))
    needs = {identifiers[k]: {identifiers[i] for i in v} for k, v in after.items()}

    def ready(started: set) -> list:
        """The pending jobs, in list order, that have not started and whose needs are finished."""
        return [
            (identifier, job)
            for identifier, job in pending
            if identifier not in started and needs.get(identifier, set()) <= results.keys()
        ]

    write_json_atomic(
        sweep_dir / "sweep.json", {"jobs": {job_id(j, root): j for j in jobs}, "versions": versions(), "root": root}
    )

    def _finish(identifier, record):
        results[identifier] = record
        if on_result is not None:
            on_result(identifier, record)

    if not pending:
        return results
    if ray_address is not None:
        import ray  # optional: `pip install dvrk-sf[ray]`

        if not ray.is_initialized():
            if ray_address == "local":
                # A throw-away instance for this sweep. Ray is opt-in: its servers bind as Ray decides
                # (2.60 resolves 127.0.0.1 to the node's address), so use it on a trusted network.
                ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=ray_address, log_to_driver=False)
        remote = ray.remote(execute_job)
        started, futures = set(), {}
        while len(started) < len(pending) or futures:
            for identifier, job in ready(started):  # Ray schedules what is submitted on its own resources
                started.add(identifier)
                futures[remote.remote(job, str(sweep_dir / identifier), root)] = identifier
            if not futures:
                raise RuntimeError("sweep: jobs wait on each other in a circle (after)")
            done, _ = ray.wait(list(futures), num_returns=1)
            for future in done:
                _finish(futures.pop(future), ray.get(future))
    elif workers > 1:
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
            started, futures = set(), {}
            while len(started) < len(pending) or futures:
                for identifier, job in ready(started)[: workers - len(futures)]:
                    started.add(identifier)
                    futures[pool.submit(execute_job, job, str(sweep_dir / identifier), root)] = identifier
                if not futures:
                    raise RuntimeError("sweep: jobs wait on each other in a circle (after)")
                done, _ = concurrent.futures.wait(futures, return_when=concurrent.futures.FIRST_COMPLETED)
                for future in done:
                    _finish(futures.pop(future), future.result())
    else:
        started = set()
        while len(started) < len(pending):
            waiting = ready(started)
            if not waiting:
                raise RuntimeError("sweep: jobs wait on each other in a circle (after)")
            identifier, job = waiting[0]
            started.add(identifier)
            _finish(identifier, execute_job(job, str(sweep_dir / identifier), root))
    return results

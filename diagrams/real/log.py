"""The run log of ``dvrk-sf real``: ``log.jsonl``, one JSON object a line, appended with one ``os.write`` each
(so a crash never leaves a torn line; fsync at episode ends), and a transport wrapper that logs every
command sent to an arm."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import time

import numpy as np


def plain(value):
    """JSON-ready copy: arrays and dataclasses to lists/dicts, NaN/Inf to null (strict JSON for any reader)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return plain(dataclasses.asdict(value))
    return str(value)


class RunLog:
    """JSON-lines log. Each record is written with a single ``os.write`` on an O_APPEND descriptor (no torn
    or interleaved lines, and nothing waits in a Python buffer if the process dies); `sync()` fsyncs."""

    def __init__(self, path, fsync: bool = True):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._fsync = fsync
        self._start = time.monotonic()
        self.records = 0

    def write(self, event: str, **fields) -> None:
        if self._fd is None:
            raise ValueError(f"run log {self.path} is closed")
        record = {"event": event, "wall_time": time.time(), "elapsed": time.monotonic() - self._start, **fields}
        line = json.dumps(plain(record), allow_nan=False, separators=(",", ":")) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        self.records += 1

    def sync(self) -> None:
        if self._fd is not None and self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            self.sync()
            os.close(self._fd)
            self._fd = None


# A run log holds a record per control tick: hours of a run fit well below this.
RUN_LOG_BYTES = 1 << 30


def read_run_log(path) -> list[dict]:
    """The records of a run log, in order; a file that is not a bounded regular file of JSON lines is refused
    naming the file (and the line)."""
    from dvrk_drake.validation import read_bounded

    records = []
    text = read_bounded(path, "run log", RUN_LOG_BYTES).decode("utf-8", "replace")
    lines = text.splitlines()
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as error:
            if number == len(lines) and not text.endswith("\n"):
                break  # the last write of a run that was killed, torn: everything before it is kept
            raise ValueError(f"run log {path}: line {number} is not a JSON record ({error.msg})") from None
    return records


class LoggedTransport:
    """A transport that writes every command it sends into the run log, then forwards it unchanged."""

    def __init__(self, transport, arm_name: str, log: RunLog):
        self._transport, self._arm_name, self._log = transport, arm_name, log

    def send(self, command: str, payload) -> None:
        try:
            self._transport.send(command, payload)
        except (OSError, ConnectionError) as error:
            self._log.write("command_failed", arm=self._arm_name, command=command, payload=payload, error=str(error))
            raise
        self._log.write("command", arm=self._arm_name, command=command, payload=payload)

    def __getattr__(self, name):
        return getattr(self._transport, name)

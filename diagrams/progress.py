"""Progress for long commands: a tqdm bar on a terminal, plain lines (about every tenth) in a log."""

from __future__ import annotations

import sys
import time


class PlainProgress:
    """tqdm's update / set_postfix / close, printing one line per `every` fraction of the total to stderr."""

    def __init__(self, total: int, initial: int = 0, desc: str = "", unit: str = "it", every: float = 0.1, stream=None):
        self.total, self.count, self.desc, self.unit = int(total), int(initial), desc, unit
        self.step = max(1, int(self.total * every))
        self.postfix = ""
        self.stream = stream if stream is not None else sys.stderr
        self.started = time.perf_counter()
        self._next = (self.count // self.step + 1) * self.step

    def set_postfix(self, **values) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def update(self, count: int = 1) -> None:
        self.count += int(count)
        if self.count >= self._next or self.count >= self.total:
            self._next = (self.count // self.step + 1) * self.step
            self._print()

    def _print(self) -> None:
        elapsed = time.perf_counter() - self.started
        extra = f" ({self.postfix})" if self.postfix else ""
        print(
            f"{self.desc}: {self.count}/{self.total} {self.unit} in {elapsed:.0f} s{extra}",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        pass


def progress_bar(total: int, initial: int = 0, desc: str = "", unit: str = "it"):
    """A tqdm bar when stderr is a terminal, else `PlainProgress` (no control characters in logs)."""
    if sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True)
    return PlainProgress(total, initial, desc, unit)


def wrap(iterable, desc: str = "", unit: str = "item"):
    """Iterate with progress (see progress_bar); the total is taken from len() when there is one."""
    items = list(iterable)
    bar = progress_bar(len(items), desc=desc, unit=unit)
    for item in items:
        yield item
        bar.update(1)
    bar.close()

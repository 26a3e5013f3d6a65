"""The one registry shape of the project: names mapped to entries in registration order, read live (tasks in
diagrams.tasks.registry, methods in diagrams.learners.methods, real-world protocols in diagrams.real.protocols)."""

from __future__ import annotations

from collections.abc import Callable


class Registry(dict):
    """A dict of name -> entry that refuses a second registration of a name and names the known ones when a
    lookup fails; `what` is how its errors name a key (e.g. 'task name', 'method')."""

    def __init__(self, what: str):
        super().__init__()
        self.what = what

    def check_free(self, name: str) -> None:
        """Raise ValueError if `name` is registered already (for a caller that validates more before `add`)."""
        if name in self:
            raise ValueError(f"{self.what} {name!r} is registered twice")

    def add(self, name: str, entry):
        self.check_free(name)
        self[name] = entry
        return entry

    def lookup(self, name: str):
        if name not in self:
            raise ValueError(f"{self.what}: expected one of {tuple(self)}, got {name!r}")
        return self[name]

    def names(self, keep: Callable | None = None) -> tuple:
        """The registered names, in registration order, of the entries `keep(entry)` accepts (all by default)."""
        return tuple(name for name, entry in self.items() if keep is None or keep(entry))

"""The files the package writes, and the paths recorded in them: the lowest layer of `diagrams`.

Every file is written atomically (a synced temporary file in the same folder, then os.replace: readers see the
old file or the new one, never half of one), with the permissions the user's umask asks for. A record's paths
inside its run folder can be written relative to it (`ROOT_MARK`, `rebase_paths`), so a moved run folder keeps
its ids, cache keys and results. Reading files bounded is dvrk_drake.validation's (`read_bounded`,
`read_text_bounded`)."""

from __future__ import annotations

import json
import os
import pathlib
import tempfile

ROOT_MARK = "<run folder>"


def publish(temporary, path) -> None:
    """Give a finished temporary file the permissions the user's umask asks for (mkstemp makes 0600, which a
    colleague on a shared lab machine cannot read) and move it into place atomically."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)
    os.replace(temporary, path)


def write_bytes_atomic(path, data: bytes) -> pathlib.Path:
    """Write `data` via a synced temporary file in the same folder and os.replace: readers see the old file
    or the new one, never half of one."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        publish(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.remove(temporary)
    return path


def write_text_atomic(path, text: str) -> pathlib.Path:
    """`write_bytes_atomic` of `text` in UTF-8."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path, payload) -> pathlib.Path:
    return write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=True, default=float))


def rebase_paths(value, old: str, new: str):
    """`value` with every string that is `old` or a path under it moved onto `new` (recursively), also after
    a `kind:` prefix: a load_adl spec such as `egodex:PATH` names a path too."""
    if isinstance(value, str):
        kind, colon, rest = value.partition(":")
        for prefix, path in (("", value), (kind + colon, rest)):
            if path == old or path.startswith(old + os.sep):
                return prefix + new + path[len(old) :]
        return value
    if isinstance(value, dict):
        return {key: rebase_paths(item, old, new) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [rebase_paths(item, old, new) for item in value]
    return value

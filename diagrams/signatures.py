"""Signatures for the files the project writes in a format that can run code when loaded: stable-baselines3's
zips (cloudpickled spaces and schedules) and its pickled replay buffers. Such a file is loaded only when this
user's dvrk-sf wrote it.

At write time an HMAC-SHA256 of the bytes, under a key private to the user, is recorded beside the file
(`<file>.sig`, JSON) or inside the project's own container. Before loading, the file is read once, its HMAC
checked, and those checked bytes (never the path again) handed to the loader. A plain hash beside the file
would not do: whoever can replace the file can replace its hash; the key is what they lack. Jupyter's notebook
trust works this way.

The key: the file named by $DVRK_SF_KEY_FILE, else $XDG_CONFIG_HOME/dvrk-sf/file-key (~/.config when unset),
32 random bytes made on the first signed write with mode 0600; a key others can read or write is refused.
`dvrk-sf trust FILE` signs a file you vouch for (one copied from another machine).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import pathlib
import secrets
import stat

from diagrams.files import write_bytes_atomic, write_text_atomic
from dvrk_drake.validation import CONFIG_BYTES, parse_json, read_bounded

SIGNATURE_SUFFIX = ".sig"
SIGNATURE_FORMAT = 1
KEY_BYTES = 32


class UntrustedFile(ValueError):
    """A file that can run code when loaded and that this user's dvrk-sf did not sign."""


def key_path() -> pathlib.Path:
    if os.environ.get("DVRK_SF_KEY_FILE"):
        return pathlib.Path(os.environ["DVRK_SF_KEY_FILE"])
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return pathlib.Path(config) / "dvrk-sf" / "file-key"


def _key(create: bool) -> bytes | None:
    """The user's signing key; made when `create` and absent; None when absent and not `create`."""
    path = key_path()
    if create and not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:
            handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass  # another process made it first
        else:
            with os.fdopen(handle, "wb") as stream:
                stream.write(secrets.token_bytes(KEY_BYTES))
    if not path.exists():
        return None
    mode = os.stat(path).st_mode
    if stat.S_IMODE(mode) & 0o077:
        raise ValueError(
            f"signing key {path}: readable or writable by others (mode {stat.S_IMODE(mode):o}); expected 600 "
            f"(chmod 600 {path})"
        )
    key = read_bounded(path, "signing key", 4096)
    if len(key) < KEY_BYTES:
        raise ValueError(f"signing key {path}: {len(key)} bytes; expected at least {KEY_BYTES}")
    return key


def sign_bytes(data: bytes) -> str:
    """The HMAC-SHA256 of `data` under the user's key (made if absent), hex."""
    return hmac.new(_key(create=True), data, hashlib.sha256).hexdigest()


def verify_bytes(data: bytes, signature, where: str, what: str) -> None:
    """UntrustedFile naming `where` unless `signature` is `data`'s HMAC under the user's key."""
    key = _key(create=False)
    if key is None:
        _refuse(where, what, f"there is no signing key on this machine ({key_path()}), so dvrk-sf did not write it")
    expected = hmac.new(key, data, hashlib.sha256).hexdigest()
    if not isinstance(signature, str) or not hmac.compare_digest(expected, signature):
        _refuse(where, what, "its signature does not match: changed since it was written, or written under another key")


def signature_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    return path.with_name(path.name + SIGNATURE_SUFFIX)


def write_signature(path, data: bytes) -> pathlib.Path:
    """Record `data`'s signature beside `path` (the bytes written there), atomically."""
    record = {
        "format": SIGNATURE_FORMAT,
        "hmac_sha256": sign_bytes(data),
        "sha256": hashlib.sha256(data).hexdigest(),
        "bytes": len(data),
    }
    return write_text_atomic(signature_path(path), json.dumps(record, indent=2, sort_keys=True))


def write_signed(path, data: bytes) -> pathlib.Path:
    """Write `data` at `path` atomically, then its signature beside it."""
    write_bytes_atomic(path, data)
    write_signature(path, data)
    return pathlib.Path(path)


def read_verified(path, what: str, limit: int) -> bytes:
    """The bytes of `path` (a regular file of at most `limit` bytes) if the signature beside it is theirs
    under the user's key; UntrustedFile saying why and how to override otherwise."""
    path = pathlib.Path(path)
    data = read_bounded(path, what, limit)
    sidecar = signature_path(path)
    if not sidecar.exists():
        _refuse(path, what, f"no signature is beside it ({sidecar.name}), so this dvrk-sf did not write it")
    record = parse_json(read_bounded(sidecar, "signature", CONFIG_BYTES).decode("utf-8", "replace"), str(sidecar))
    if not isinstance(record, dict) or record.get("format") != SIGNATURE_FORMAT:
        _refuse(path, what, f"{sidecar.name} is not a dvrk-sf signature (format {SIGNATURE_FORMAT})")
    verify_bytes(data, record.get("hmac_sha256"), str(path), what)
    return data


def _refuse(where, what: str, reason: str):
    raise UntrustedFile(
        f"{where}: refused: {what} can run code when loaded, and {reason}. Only files signed with this user's "
        f"key are loaded. If you know where the file came from and trust it, sign it with "
        f"`dvrk-sf trust {where}`"
    )

"""`dvrk-sf trust FILE`: sign a file you vouch for, so that dvrk-sf loads it although it can run code.

    dvrk-sf trust runs/RUN/runs/JOB/sb3-policy.zip

dvrk-sf loads a file that holds pickles (an SB3 policy zip, a saved learner run `sb3-progress.pt`) only when
it carries this user's signature (`diagrams.signatures`); files it wrote itself do. Sign a file from elsewhere
(another machine, another user) only when you know where it came from: loading it runs whatever it holds.
"""

from __future__ import annotations

import hashlib
import io
import pathlib


def register(parser):
    parser.add_argument("files", nargs="+", metavar="FILE", help="SB3 policy zips or saved learner runs to sign")


def run(args) -> int:
    from diagrams.signatures import write_signature
    from dvrk_drake.validation import read_bounded

    for name in args.files:
        path = pathlib.Path(name)
        try:
            data = read_bounded(path, "file to sign", 1 << 33)
            if path.suffix == ".pt":
                _sign_progress(path)
            else:
                write_signature(path, data)
        except (OSError, ValueError) as error:
            print(f"dvrk-sf trust: {error}")
            return 2
        # The digest to compare with the one its source gives: signing vouches for exactly these bytes.
        print(f"{path}: sha256 {hashlib.sha256(data).hexdigest()}, signed with this user's key; dvrk-sf will load it")
    return 0


def _sign_progress(path: pathlib.Path) -> None:
    """Re-sign a saved learner run in place (its signature sits inside: diagrams.learners.sb3_runner.save_progress)."""
    import torch

    from diagrams.files import write_bytes_atomic
    from diagrams.learners.sb3_runner import PROGRESS_BYTES, PROGRESS_FORMAT
    from diagrams.signatures import sign_bytes
    from dvrk_drake.validation import read_bounded

    try:
        outer = torch.load(io.BytesIO(read_bounded(path, "saved learner run", PROGRESS_BYTES)), weights_only=True)
    except Exception as error:  # noqa: BLE001 - whatever torch raises, the file is not one
        raise ValueError(f"{path}: not a saved learner run ({type(error).__name__})") from None
    if (
        not isinstance(outer, dict)
        or outer.get("format") != PROGRESS_FORMAT
        or not isinstance(outer.get("state"), bytes)
    ):
        raise ValueError(f"{path}: not a saved learner run of format {PROGRESS_FORMAT}")
    outer["signature"] = sign_bytes(outer["state"])
    payload = io.BytesIO()
    torch.save(outer, payload)
    write_bytes_atomic(path, payload.getvalue())

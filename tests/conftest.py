"""Shared test set-up. Imports nothing heavy, so `pytest tests/sf_policy` runs without Drake.

Layout: the tests of each package sit in `tests/dvrk_drake`, `tests/sf_policy` and `tests/diagrams`; tests of the
whole project (README example, layering, main job) in `tests/project`. Every folder is a package (`__init__.py`),
so test modules are named `tests.<folder>.<file>` and equal basenames in two folders do not clash. The fake-dVRK
rig (loopback scenario, pinned clients, fakes started at home, the station contract) is the plain module
`tests/dvrk_drake/fake_rig.py`; test files import it, never each other.

Markers (pyproject.toml): `slow` (end-to-end runs), `browser` (needs headless Chromium), `realtime` (real-time
loops on loopback sockets, sensitive to a loaded machine). Deselect with e.g. `-m "not browser"`.
"""

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _signing_key(tmp_path_factory):
    """Files the tests sign (SB3 zips, learner runs) use a key of the session's own, not the user's."""
    os.environ["DVRK_SF_KEY_FILE"] = str(tmp_path_factory.mktemp("key") / "file-key")
    yield
    os.environ.pop("DVRK_SF_KEY_FILE", None)

"""Shared test set-up. Imports nothing heavy, so `pytest tests/sf_policy` runs without Drake.

Markers (pyproject.toml): `slow` (end-to-end runs), `browser` (needs headless Chromium), `realtime` (real-time
loops on loopback sockets, sensitive to a loaded machine). Deselect with e.g. `-m "not browser"`.
"""

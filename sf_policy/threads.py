"""Native thread pools pinned to what the project's work needs: one thread by default.

The agents' matrices are small (a GPI decision is a few 256 x 64 products; an RLS update a 64 x 64 one), so a
BLAS or OpenMP pool of as many threads as cores only adds synchronisation and contends with the env and the
other sweep workers: measured on a 2-core machine, one GPI decision took 6-14 ms with numpy's OpenBLAS at its
default and 1.2-1.8 ms with one thread, with the same answers (docs/history.md, "Speed").

`pin_native_threads(n)` sets torch's intra-op pool and every BLAS / OpenMP pool loaded in the process
(threadpoolctl) to `n`, and the environment variables those libraries read at start-up, so that a torch
imported later and processes started from this one (sweep workers, spawned pools) start pinned too.
"""

from __future__ import annotations

import os
import sys

import threadpoolctl

# Read by OpenBLAS, MKL, BLIS and OpenMP runtimes when they load.
THREAD_ENVIRONMENT = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")
_limits = None


def pin_native_threads(count: int = 1) -> dict:
    """Pin torch and every native thread pool of this process (and its future children) to `count` threads;
    returns `native_thread_settings()`."""
    global _limits
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"threads: expected a positive integer, got {count!r}")
    for name in THREAD_ENVIRONMENT:
        os.environ[name] = str(count)
    torch = sys.modules.get("torch")  # not imported here: the hardware commands never load it
    if torch is not None and torch.get_num_threads() != count:
        torch.set_num_threads(count)
    # Kept for the process's life: threadpool_limits used as a call (not a context) holds until restored.
    _limits = threadpoolctl.threadpool_limits(limits=count)
    return native_thread_settings()


def native_thread_settings() -> dict:
    """Threads per pool as they are now: torch's intra-op pool, and each native library threadpoolctl sees
    (by its prefix and API), for benchmark reports."""
    pools = {
        f"{info['user_api']}:{info['prefix']}": int(info["num_threads"]) for info in threadpoolctl.threadpool_info()
    }
    torch = sys.modules.get("torch")
    return {"torch_intraop": None if torch is None else int(torch.get_num_threads()), **pools}

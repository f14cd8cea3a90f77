"""Test distribution over the xdist workers (``--dist loadgroup`` in pyproject.toml).

Tests go to the workers one by one, so that the long ones spread over every core. Those of a file that has a
module- or session-scoped fixture of its own (a JSBSim flight, a trim, a campaign) are one group: the fixture
is built once, on one worker, as with ``--dist loadfile``.

Each worker's BLAS runs one thread: the workers already take every core, and OpenBLAS threads fighting the other
worker for them made eigenvalue-heavy tests up to 7x slower (a sampled-data margin test: 80 s instead of 11 s
beside a busy process). Set before numpy loads in the worker, and inherited by the processes it starts.
"""

from __future__ import annotations

import os

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_name, "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # numpy may already be loaded (a plugin): limit it where it stands

SHARED_SCOPES = ("module", "package", "session")


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__ if item.module is not None else None
        defs = getattr(item, "_fixtureinfo", None)
        if module is None or defs is None:
            continue
        shared = any(fd.scope in SHARED_SCOPES and fd.func.__module__ == module
                     for chain in defs.name2fixturedefs.values() for fd in chain)
        if shared:
            item.add_marker(pytest.mark.xdist_group(module))

"""``map_tasks``: a serial run and a two-worker dask LocalCluster give byte-identical
results, in item order, with the caller's profile seen by every task."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from proofs_check.engine import map_tasks


def sweep_point(item):
    """A small seeded sweep cell: a least-squares slope of noisy data (pure in its item)."""
    seed, n = item
    rng = np.random.default_rng(seed)
    x = np.log(np.arange(1, n + 1, dtype=float))
    y = -0.5 * x + 0.1 * rng.standard_normal(n)
    slope = float(np.polyfit(x, y, 1)[0])
    return {"seed": seed, "n": n, "slope": slope, "profile": os.environ.get("LEXISAFE_PROFILE")}


ITEMS = [(s, n) for s in range(3) for n in (20, 50)]


def test_serial_and_two_workers_are_byte_identical():
    serial = map_tasks(
        sweep_point, ITEMS, scheduler="serial", progress=False, env={"LEXISAFE_PROFILE": "ci"}
    )
    local = map_tasks(
        sweep_point,
        ITEMS,
        scheduler="local",
        n_workers=2,
        progress=False,
        env={"LEXISAFE_PROFILE": "ci"},
    )
    assert json.dumps(serial) == json.dumps(local)
    assert [r["seed"] for r in local] == [s for s, _ in ITEMS]  # item order, not finish order
    assert all(r["profile"] == "ci" for r in local)
    # negative control: another seed gives other bytes, so the comparison can fail
    other = map_tasks(sweep_point, [(9, 20)], scheduler="serial", progress=False)
    assert json.dumps(other[0]["slope"]) != json.dumps(serial[0]["slope"])


def test_unknown_scheduler_address_is_an_error():
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}), pytest.raises(OSError):
        map_tasks(sweep_point, ITEMS[:1], scheduler="tcp://127.0.0.1:1", progress=False)

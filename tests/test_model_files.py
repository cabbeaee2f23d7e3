"""``save_cmdp`` / ``load_cmdp``: a model round-trips exactly, dense and sparse, and a file
that is not a model is an ``InvalidCMDPError`` naming it."""

import numpy as np
import pytest
import scipy.sparse as sp

from lexi_tabular import InvalidCMDPError, driving_cmdp, garnet
from lexi_tabular.model_files import load_cmdp, save_cmdp


def _same(a, b):
    Pa = a.P.toarray() if sp.issparse(a.P) else a.P
    Pb = b.P.toarray() if sp.issparse(b.P) else b.P
    return (
        np.array_equal(Pa, Pb)
        and sp.issparse(a.P) == sp.issparse(b.P)
        and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("r", "c", "d0", "kappa"))
        and a.gamma == b.gamma
        and a.r_bound == b.r_bound
        and a.c_bound == b.c_bound
        and a.cost_names == b.cost_names
        and a.info == b.info
        and (a.terminal is None) == (b.terminal is None)
    )


@pytest.mark.parametrize("sparse", [False, True])
def test_round_trip_is_exact(tmp_path, sparse):
    m = garnet(12, 3, 3, K=2, gamma=0.9, rng=4, sparse=sparse).with_thresholds([2.0, np.inf])
    back = load_cmdp(save_cmdp(m, tmp_path / "m"))
    assert _same(m, back)
    d = driving_cmdp()
    assert _same(d, load_cmdp(save_cmdp(d, tmp_path / "d.npz")))
    # negative control: a different model is told apart
    assert not _same(m, garnet(12, 3, 3, K=2, gamma=0.9, rng=5, sparse=sparse))


def test_bad_files_are_named_errors(tmp_path):
    p = save_cmdp(garnet(5, 2, 2, K=1, gamma=0.5, rng=0), tmp_path / "m.npz")
    data = p.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    for name, match in (
        ("cut.npz", "not a readable"),
        ("other.npz", "no model header"),
        ("missing.npz", "no such"),
    ):
        with pytest.raises(InvalidCMDPError, match=match):
            load_cmdp(tmp_path / name)
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["d0"] = np.full(5, 0.3)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InvalidCMDPError, match="bad.npz: d0"):
        load_cmdp(tmp_path / "bad.npz")

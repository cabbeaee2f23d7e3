"""TabularCMDP: every validation rule rejected with its message; valid input accepted."""

import numpy as np
import pytest
import scipy.sparse as sp

from lexi_tabular import InvalidCMDPError, TabularCMDP


def base(**over):
    S, A, K = 3, 2, 2
    P = np.zeros((S, A, S))
    P[:, :, 0] = 0.5
    P[:, :, 1] = 0.5
    kw = dict(
        P=P,
        r=np.full((S, A), 0.5),
        c=np.full((K, S, A), 0.25),
        gamma=0.9,
        d0=np.array([1.0, 0.0, 0.0]),
        kappa=[1.0, 2.0],
    )
    kw.update(over)
    return kw


def bad_P_row():
    P = base()["P"].copy()
    P[1, 0, 2] = 0.3
    return P


def neg_P():
    P = base()["P"].copy()
    P[2, 1, 0] = -0.5
    P[2, 1, 1] = 1.5
    return P


def nan_r():
    r = base()["r"].copy()
    r[1, 1] = np.nan
    return r


def neg_c():
    c = base()["c"].copy()
    c[1, 2, 0] = -0.1
    return c


def inf_d0():
    return np.array([np.inf, 0.0, 0.0])


REJECTED = [
    # (what changes, the words the message must contain)
    ({"P": np.ones((3, 2, 4)) / 4}, ["P", "shape"]),
    ({"P": bad_P_row()}, ["P[s=1, a=0", "sums to"]),
    ({"P": neg_P()}, ["P[s=2, a=1, s2=0]", ">= 0"]),
    ({"r": nan_r()}, ["r[1, 1]", "not finite"]),
    ({"r": np.full((3, 2), -1.0)}, ["r[0, 0]", ">= 0"]),
    ({"r": np.full((3, 2), 2.0), "r_bound": 1.0}, ["r[0, 0]", "bound"]),
    ({"c": neg_c()}, ["c[1, 2, 0]", ">= 0"]),
    ({"c": np.full((2, 3, 3), 0.1)}, ["c", "shape"]),
    ({"c": np.full((3, 2), 0.1)}, ["c", "(K, S, A)"]),
    ({"c": np.full((2, 3, 2), 5.0), "c_bound": 1.0}, ["c[0, 0, 0]", "bound"]),
    ({"gamma": 1.0}, ["gamma", "[0, 1)"]),
    ({"gamma": -0.1}, ["gamma", "[0, 1)"]),
    ({"gamma": "x"}, ["gamma"]),
    ({"d0": np.array([0.5, 0.2, 0.2])}, ["d0", "not 1"]),
    ({"d0": np.array([1.2, -0.2, 0.0])}, ["d0[1]", ">= 0"]),
    ({"d0": inf_d0()}, ["d0[0]", "not finite"]),
    ({"d0": np.array([1.0, 0.0])}, ["d0", "shape"]),
    ({"kappa": [1.0]}, ["kappa", "2 thresholds"]),
    ({"kappa": [1.0, np.nan]}, ["kappa[1]", "NaN"]),
    ({"terminal": [True, False]}, ["terminal", "shape"]),
    ({"cost_names": ["crash"]}, ["cost_names", "2 names"]),
    ({"r_bound": -1.0}, ["r_bound", "> 0"]),
    ({"P": sp.csr_matrix(np.ones((6, 4)) / 4)}, ["sparse P", "(S*A, S)"]),
]


@pytest.mark.parametrize("change,words", REJECTED, ids=[",".join(c) for c, _ in REJECTED])
def test_invalid_input_is_rejected_with_its_reason(change, words):
    with pytest.raises(InvalidCMDPError) as info:
        TabularCMDP(**base(**change))
    for w in words:
        assert w in str(info.value), (w, str(info.value))
    assert isinstance(info.value, ValueError)


def test_sparse_row_sum_error_names_the_pair():
    P = base()["P"].reshape(6, 3).copy()
    P[5, 2] = 0.5  # (s=2, a=1) now sums to 1.5
    with pytest.raises(InvalidCMDPError, match=r"P\[s=2, a=1, :\]"):
        TabularCMDP(**base(P=sp.csr_matrix(P)))


def test_valid_input_is_accepted_and_read_only():
    m = TabularCMDP(**base())
    assert (m.S, m.A, m.K) == (3, 2, 2)
    for arr in (m.P, m.r, m.c, m.d0, m.kappa):
        assert arr.dtype == np.float64
        assert not arr.flags.writeable
    with pytest.raises(ValueError):
        m.r[0, 0] = 1.0
    with pytest.raises(AttributeError):
        m.gamma = 0.5  # frozen


def test_inputs_are_copied():
    kw = base()
    r = kw["r"]
    m = TabularCMDP(**kw)
    r[0, 0] = 0.9
    assert m.r[0, 0] == 0.5


def test_k_zero_and_default_thresholds():
    m = TabularCMDP(**base(c=None, kappa=None))
    assert m.K == 0 and m.kappa.shape == (0,)
    m2 = TabularCMDP(**base(kappa=None))
    assert np.isinf(m2.kappa).all()


def test_row_sum_tolerance_is_stated_and_applied():
    P = base()["P"].copy()
    P[0, 0, 0] += 1e-10  # within ROW_SUM_TOL = 1e-8
    TabularCMDP(**base(P=P))
    P[0, 0, 0] += 1e-7
    with pytest.raises(InvalidCMDPError):
        TabularCMDP(**base(P=P))


def test_helpers():
    m = TabularCMDP(**base(cost_names=["crash", "speed"]))
    assert m.with_gamma(0.5).gamma == 0.5
    np.testing.assert_array_equal(m.with_thresholds([3.0, 4.0]).kappa, [3.0, 4.0])
    m2 = m.reorder_costs([1, 0])
    assert m2.cost_names == ("speed", "crash")
    np.testing.assert_array_equal(m2.kappa, [2.0, 1.0])
    assert m2.c.shape == m.c.shape
    assert m.reorder_costs([1]).K == 1
    with pytest.raises(InvalidCMDPError, match="out of range"):
        m.reorder_costs([2])
    with pytest.raises(InvalidCMDPError, match="twice"):
        m.reorder_costs([0, 0])
    assert m.r_max == 0.5 and m.c_max == 0.25
    assert TabularCMDP(**base(r_bound=1.0)).r_max == 1.0
    assert m.horizon == pytest.approx(10.0)
    text = repr(m)
    assert "S=3" in text and "A=2" in text and "K=2" in text and "gamma=0.9" in text


def test_sparse_and_dense_views_agree():
    m = TabularCMDP(**base())
    ms = m.replace(P=sp.csr_matrix(m.P_flat))
    assert ms.is_sparse and not m.is_sparse
    np.testing.assert_array_equal(ms.P_dense(), m.P)
    np.testing.assert_array_equal(ms.P_flat.toarray(), m.P_flat)
    assert "sparse" in repr(ms)

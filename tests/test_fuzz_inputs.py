"""Fuzzing the public entry points with malformed inputs: only the project's named errors
(or a documented warning) come out, never a bare numpy / scipy / torch / h5py exception.

Each search starts from a valid input and breaks it in one or two drawn ways (wrong
shapes, NaN / inf, negative probabilities, rows not summing to 1, gamma out of range,
wrong dtypes, missing or truncated keys, truncated files). ``outcome`` runs a call and
accepts a result, one of ``NAMED``, or a warning of ``DOCUMENTED_WARNINGS``; anything else
fails the test with ``BareException`` / ``StrayWarning``. The controls at the end show that
the same machinery catches a bare exception and a stray warning.

Hypothesis runs under the project's profile (the root ``conftest.py``: derandomized ``ci``);
``max_examples`` is kept small here so the file runs in well under 20 s.
"""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lexi_deep import DeviceUnavailableError, LexiSafeConfig, ReplayBuffer, train
from lexi_deep.buffer import safe_trajectory_mask
from lexi_tabular import (
    InfeasibleError,
    InvalidCMDPError,
    InvalidDatasetError,
    InvalidPolicyError,
    KLBall,
    OfflineDataset,
    SolverError,
    SolverInaccurateWarning,
    Support,
    TabularCMDP,
    evaluate,
    lexisafe_tabular,
    sample_dataset,
    solve_cmdp,
    solve_lexicographic,
)
from lexi_tabular.data import DSRLDataset, load_dsrl, uniform_behaviour
from lexi_tabular.data.files import write_arrays
from lexi_tabular.errors import InfeasibleThresholdWarning, InvalidRestrictionError
from lexi_tabular.generators import garnet

torch.set_num_threads(1)

#: The project's named errors: what a malformed input may raise.
NAMED = (
    InvalidCMDPError,
    InvalidRestrictionError,
    InvalidDatasetError,
    InvalidPolicyError,
    InfeasibleError,
    SolverError,
    DeviceUnavailableError,
)
#: The warnings the project documents (anything else is a stray numpy / torch warning).
DOCUMENTED_WARNINGS = (InfeasibleThresholdWarning, SolverInaccurateWarning)


class BareException(AssertionError):
    """A call let a bare (unnamed) exception out."""


class StrayWarning(AssertionError):
    """A call emitted a warning the project does not document."""


def outcome(fn):
    """Run ``fn()``: its result, or the named error it raised (returned, not raised).

    Raises ``BareException`` for any other exception and ``StrayWarning`` for a warning
    outside ``DOCUMENTED_WARNINGS``."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        try:
            out = fn()
        except NAMED as exc:
            out = exc
        except Exception as exc:  # the point of the test: nothing else may escape
            raise BareException(f"{type(exc).__module__}.{type(exc).__name__}: {exc}") from exc
    stray = [w for w in rec if not issubclass(w.category, DOCUMENTED_WARNINGS)]
    if stray:
        raise StrayWarning("; ".join(f"{w.category.__name__}: {w.message}" for w in stray))
    return out


# ------------------------------------------------------------------ malformed models
def _valid_model_kwargs(S, A, K, seed):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) + 0.1
    P /= P.sum(axis=-1, keepdims=True)
    return dict(
        P=P,
        r=rng.random((S, A)),
        c=rng.random((K, S, A)),
        gamma=0.9,
        d0=np.full(S, 1.0 / S),
        kappa=np.full(K, 100.0),
    )


def _P_float32(P):
    P32 = P.astype(np.float32)
    P32 /= P32.sum(axis=-1, keepdims=True)
    return P32.astype(np.float64)


def _poke(arr, value, at):
    arr = np.array(arr, dtype=np.float64)
    if arr.size:
        arr.reshape(-1)[at % arr.size] = value
    return arr


#: Ways to break one field of a model: ``(field, function(value, draw_int) -> new value)``.
MODEL_BREAKS = {
    "P_shape_S": ("P", lambda v, i: v[:, :, :-1] if v.shape[2] > 1 else v[:, :, :0]),
    "P_shape_A": ("P", lambda v, i: v[:, :1] if v.shape[1] > 1 else np.concatenate([v, v], 1)),
    "P_2d": ("P", lambda v, i: v[:, 0]),
    "P_nan": ("P", lambda v, i: _poke(v, np.nan, i)),
    "P_inf": ("P", lambda v, i: _poke(v, np.inf, i)),
    "P_negative": ("P", lambda v, i: _poke(v, -0.5, i)),
    "P_row_scaled": ("P", lambda v, i: v * 1.01),
    "P_float32": ("P", lambda v, i: _P_float32(v)),
    "P_complex": ("P", lambda v, i: v + 1j),
    "P_strings": ("P", lambda v, i: np.full(v.shape, "x")),
    "P_ragged": ("P", lambda v, i: [[[1.0]], [[0.5, 0.5]]]),
    "P_none": ("P", lambda v, i: None),
    "P_object": ("P", lambda v, i: np.array([object()] * v.size, dtype=object).reshape(v.shape)),
    "P_sparse_shape": ("P", lambda v, i: sp.csr_matrix(v.reshape(v.shape[0], -1))),
    "P_sparse_nan": ("P", lambda v, i: sp.csr_matrix(_poke(v, np.nan, i).reshape(-1, v.shape[2]))),
    "r_shape": ("r", lambda v, i: np.concatenate([v, v], axis=1)),
    "r_1d": ("r", lambda v, i: v[:, 0]),
    "r_nan": ("r", lambda v, i: _poke(v, np.nan, i)),
    "r_negative": ("r", lambda v, i: _poke(v, -1.0, i)),
    "r_string": ("r", lambda v, i: "reward"),
    "r_none": ("r", lambda v, i: None),
    "c_2d": ("c", lambda v, i: np.ones(v.shape[1:])),
    "c_shape": ("c", lambda v, i: np.ones((1, v.shape[1] + 1, v.shape[2]))),
    "c_nan": ("c", lambda v, i: _poke(v, np.nan, i)),
    "c_negative": ("c", lambda v, i: _poke(v, -2.0, i)),
    "c_complex": ("c", lambda v, i: np.asarray(v) + 0j),
    "gamma_one": ("gamma", lambda v, i: 1.0),
    "gamma_negative": ("gamma", lambda v, i: -0.1),
    "gamma_nan": ("gamma", lambda v, i: float("nan")),
    "gamma_string": ("gamma", lambda v, i: "0.9x"),
    "gamma_none": ("gamma", lambda v, i: None),
    "gamma_list": ("gamma", lambda v, i: [0.9, 0.8]),
    "d0_shape": ("d0", lambda v, i: np.append(v, 0.0)),
    "d0_sum": ("d0", lambda v, i: v * 0.5),
    "d0_negative": ("d0", lambda v, i: _poke(v, -1.0, i) / _poke(v, -1.0, i).sum()),
    "d0_nan": ("d0", lambda v, i: _poke(v, np.nan, i)),
    "kappa_length": ("kappa", lambda v, i: np.append(v, 1.0)),
    "kappa_nan": ("kappa", lambda v, i: _poke(v, np.nan, i)),
    "kappa_string": ("kappa", lambda v, i: ["a"] * len(v)),
    "kappa_infeasible": ("kappa", lambda v, i: np.zeros_like(v) - 1.0),
    "r_bound_string": ("r_bound", lambda v, i: "big"),
    "c_bound_negative": ("c_bound", lambda v, i: -1.0),
    "terminal_shape": ("terminal", lambda v, i: [True]),
    "cost_names_string": ("cost_names", lambda v, i: "crash"),
    "state_names_number": ("state_names", lambda v, i: 3),
}


@st.composite
def malformed_models(draw):
    S, A, K = draw(st.integers(1, 4)), draw(st.integers(1, 3)), draw(st.integers(0, 2))
    kw = _valid_model_kwargs(S, A, K, draw(st.integers(0, 2**16)))
    for name in draw(st.lists(st.sampled_from(sorted(MODEL_BREAKS)), min_size=1, max_size=2)):
        key, brk = MODEL_BREAKS[name]
        kw[key] = brk(kw.get(key), draw(st.integers(0, 10_000)))
    return kw


def _model_pipeline(kw):
    """Build the model; if it is (still) valid, evaluate and solve it."""
    m = outcome(lambda: TabularCMDP(**kw))
    if isinstance(m, TabularCMDP):
        pi = np.full((m.S, m.A), 1.0 / m.A)
        outcome(lambda: evaluate(m, pi))
        outcome(lambda: solve_cmdp(m))
        if m.K:
            outcome(lambda: solve_lexicographic(m))
    return m


def fuzz_models(target, max_examples=60):
    @settings(max_examples=max_examples)
    @given(malformed_models())
    def run(kw):
        target(kw)

    return run


def test_malformed_models_give_named_errors():
    fuzz_models(_model_pipeline)()


def test_every_model_break_is_rejected_alone():
    """Each break of ``MODEL_BREAKS`` (but the ones that leave a valid model) is an
    ``InvalidCMDPError`` on its own (a table, beside the random search)."""
    still_valid = {"kappa_infeasible"}
    for name, (key, brk) in MODEL_BREAKS.items():
        kw = _valid_model_kwargs(3, 2, 2, 0)
        kw[key] = brk(kw.get(key), 4)
        got = outcome(lambda kw=kw: TabularCMDP(**kw))
        if name in still_valid:
            assert isinstance(got, TabularCMDP), name
        else:
            assert isinstance(got, InvalidCMDPError), (name, got)


# ------------------------------------------------------------------ malformed policies
POLICY_BREAKS = {
    "shape": lambda p, i: p[:, :-1] if p.shape[1] > 1 else np.concatenate([p, p], 1),
    "rows": lambda p, i: p[:-1],
    "nan": lambda p, i: _poke(p, np.nan, i),
    "inf": lambda p, i: _poke(p, np.inf, i),
    "negative": lambda p, i: _poke(p, -0.25, i),
    "row_sum": lambda p, i: p * 0.9,
    "1d": lambda p, i: p[:, 0],
    "string": lambda p, i: "uniform",
    "none": lambda p, i: None,
    "complex": lambda p, i: p + 0j,
    "ragged": lambda p, i: [[1.0], [0.5, 0.5]],
}


@st.composite
def model_and_malformed_policy(draw):
    S, A, K = draw(st.integers(2, 4)), draw(st.integers(2, 3)), draw(st.integers(1, 2))
    m = garnet(S, A, 2, K=K, gamma=0.9, rng=draw(st.integers(0, 100)))
    pi = np.full((S, A), 1.0 / A)
    name = draw(st.sampled_from(sorted(POLICY_BREAKS)))
    return m, POLICY_BREAKS[name](pi, draw(st.integers(0, 100))), name


@settings(max_examples=30)
@given(model_and_malformed_policy())
def test_malformed_policies_give_named_errors(case):
    m, pi, name = case
    calls = [
        lambda: evaluate(m, pi),
        lambda: sample_dataset(m, pi, 20, rng=0),
        lambda: lexisafe_tabular(m, pi, n_iter=1),
    ]
    if name != "none":  # Support(pi_b=None): test_known_gap_support_of_none below
        calls += [
            lambda: solve_cmdp(m, restrict=Support(pi_b=pi)),
            lambda: solve_lexicographic(m, restrict=Support(pi_b=pi)),
        ]
    for fn in calls:
        got = outcome(fn)
        assert isinstance(got, InvalidPolicyError), (name, got)


def test_every_policy_break_is_rejected_alone():
    """Each break of ``POLICY_BREAKS`` is an ``InvalidPolicyError`` from every entry point
    (the table beside the random search, so that no break depends on being drawn)."""
    m = garnet(3, 2, 2, K=1, gamma=0.9, rng=0)
    for name, brk in POLICY_BREAKS.items():
        pi = brk(np.full((3, 2), 0.5), 4)
        calls = {
            "evaluate": lambda pi=pi: evaluate(m, pi),
            "sample_dataset": lambda pi=pi: sample_dataset(m, pi, 10, rng=0),
            "lexisafe_tabular": lambda pi=pi: lexisafe_tabular(m, pi, n_iter=1),
        }
        if name != "none":
            calls["solve_cmdp"] = lambda pi=pi: solve_cmdp(m, restrict=Support(pi_b=pi))
        for where, fn in calls.items():
            got = outcome(fn)
            assert isinstance(got, InvalidPolicyError), (name, where, got)


def test_restrictions_refuse_bad_arguments_by_name():
    """``Support`` / ``KLBall`` built from arguments they cannot use raise
    ``InvalidRestrictionError``; ``outcome`` would turn a bare ``ValueError`` into a failure."""
    m = garnet(3, 2, 2, K=1, gamma=0.9, rng=0)
    bad = [
        lambda: Support(pi_b=None),
        lambda: Support(pi_b=uniform_behaviour(m), mask=np.ones((3, 2), bool)),
        lambda: Support(counts=-np.ones((3, 2))),
        lambda: Support(mask=np.ones((2, 2), bool)).allowed(m),
        lambda: KLBall(uniform_behaviour(m), -1.0),
        lambda: KLBall(uniform_behaviour(m), "0.1x"),
        lambda: KLBall(uniform_behaviour(m), None),
        lambda: KLBall(uniform_behaviour(m), True),
    ]
    for fn in bad:
        assert isinstance(outcome(fn), InvalidRestrictionError)
    assert outcome(lambda: KLBall(uniform_behaviour(m), 0.1)).eps_kl == 0.1


# ------------------------------------------------------------------ malformed datasets
def _tabular_arrays():
    m = garnet(4, 2, 2, K=1, gamma=0.9, rng=0)
    D = sample_dataset(m, uniform_behaviour(m), 40, mode="iid", rng=0)
    return {k: np.array(v) for k, v in D.arrays().items()}


def _continuous_arrays(n=40):
    rng = np.random.default_rng(0)
    o = rng.normal(size=(n, 3)).astype(np.float32)
    return {
        "observations": o,
        "actions": np.tanh(rng.normal(size=(n, 2))).astype(np.float32),
        "rewards": rng.random(n),
        "costs": rng.random(n),
        "next_observations": np.roll(o, 1, 0),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    }


TABULAR = _tabular_arrays()
CONTINUOUS = _continuous_arrays()
SIZES = {"n_states": 4, "n_actions": 2, "n_costs": 1}


def _float_poke(v, value, i):
    out = np.array(v, dtype=np.float64)
    out.reshape(-1)[i % out.size] = value
    return out


DATA_BREAKS = {
    "drop": lambda v, i: None,
    "truncate": lambda v, i: v[:-1],
    "nan": lambda v, i: _float_poke(v, np.nan, i),
    "inf": lambda v, i: _float_poke(v, -np.inf, i),
    "big": lambda v, i: _float_poke(v, 7.0 + i % 3, i),
    "negative": lambda v, i: _float_poke(v, -3.0, i),
    "fraction": lambda v, i: _float_poke(v, 0.5, i),
    "strings": lambda v, i: np.full(np.shape(v), "x"),
    "complex": lambda v, i: np.asarray(v) + 1j,
    "object": lambda v, i: np.array([None] * len(v), dtype=object),
    "scalar": lambda v, i: np.float64(1.0),
    "2d": lambda v, i: np.asarray(v).reshape(len(v), -1)[:, :1].repeat(2, axis=1),
    "3d": lambda v, i: np.asarray(v).reshape(len(v), 1, -1),
    "empty": lambda v, i: np.asarray(v)[:0],
    "bool": lambda v, i: np.ones(np.shape(v), dtype=bool),
    "wide": lambda v, i: np.asarray(v, dtype=np.float64).reshape(len(v), -1).repeat(2, axis=1),
}


@st.composite
def malformed_datasets(draw, base):
    arrays = {k: np.array(v) for k, v in base.items()}
    if draw(st.booleans()) and draw(st.integers(0, 9)) == 0:
        return {k: v[:0] for k, v in arrays.items()}  # the empty dataset
    for _ in range(draw(st.integers(1, 2))):
        key = draw(st.sampled_from(sorted(arrays)))
        name = draw(st.sampled_from(sorted(DATA_BREAKS)))
        arrays[key] = DATA_BREAKS[name](arrays[key], draw(st.integers(0, 1000)))
    return {k: v for k, v in arrays.items() if v is not None}


CFG = LexiSafeConfig(batch_size=8, hidden=4, n_layers=1, gamma=0.9, kappa=(10.0,))
_counter = itertools.count()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _write(scratch: Path, arrays, suffix, header=None):
    """Write ``arrays`` as a file, or None when the container itself cannot hold them (a
    setup limit, not the code under test: h5py has no object or complex-string dtype)."""
    path = scratch / f"d{next(_counter)}{suffix}"
    try:
        if header is None:
            if suffix == ".npz":
                np.savez(path, **arrays)
            else:
                import h5py

                with h5py.File(path, "w") as f:
                    for k, v in arrays.items():
                        f.create_dataset(k, data=v)
        else:
            write_arrays(path, arrays, header)
    except (TypeError, ValueError):
        return None
    return path


@settings(max_examples=30)
@given(malformed_datasets(TABULAR), st.sampled_from([".npz", ".h5"]))
def test_malformed_tabular_datasets_give_named_errors(scratch, arrays, suffix):
    import json

    extras = {k: arrays[k] for k in ("behaviour_policy", "initial_states") if k in arrays}
    core = {k: arrays.get(k) for k in TABULAR if k not in extras and k in TABULAR}
    core = {k: v for k, v in core.items() if k not in ("behaviour_policy", "initial_states")}
    outcome(lambda: OfflineDataset(**core, **SIZES, **extras))
    path = _write(scratch, arrays, suffix, json.dumps({**SIZES, "metadata": {}}))
    if path is not None:
        outcome(lambda: OfflineDataset.load(path))
    outcome(lambda: ReplayBuffer(arrays))
    outcome(lambda: train(CFG, arrays, 1, progress=False))


@settings(max_examples=40)
@given(malformed_datasets(CONTINUOUS), st.sampled_from([".npz", ".h5"]))
def test_malformed_dsrl_datasets_give_named_errors(scratch, arrays, suffix):
    outcome(lambda: DSRLDataset.from_mapping(arrays))
    path = _write(scratch, arrays, suffix)
    if path is not None:
        outcome(lambda: load_dsrl(path))
        outcome(lambda: OfflineDataset.load(path))
    outcome(lambda: ReplayBuffer(arrays))
    outcome(lambda: train(CFG, arrays, 1, progress=False))
    outcome(lambda: train(CFG, arrays, 1, algorithm="bc_safe", kappa_episode=1.0, progress=False))


@settings(max_examples=20)
@given(st.floats(0.0, 0.999), st.sampled_from([".npz", ".h5"]), st.booleans())
def test_truncated_files_give_named_errors(scratch, keep, suffix, dsrl):
    import json

    if dsrl:
        path = _write(scratch, CONTINUOUS, suffix)
    else:
        path = _write(scratch, TABULAR, suffix, json.dumps({**SIZES, "metadata": {}}))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    for load in (OfflineDataset.load, load_dsrl):
        got = outcome(lambda load=load: load(path))
        assert isinstance(got, InvalidDatasetError), got


@pytest.mark.parametrize("base", ["tabular", "continuous"])
def test_every_data_break_alone_gives_named_errors(base):
    """Each break of ``DATA_BREAKS`` applied to each key alone, through the validating
    constructors and BC-Safe's trajectory filter (the table beside the random searches)."""
    arrays0 = TABULAR if base == "tabular" else CONTINUOUS
    n_named = 0
    for key in sorted(arrays0):
        for brk in DATA_BREAKS.values():
            arrays = {k: np.array(v) for k, v in arrays0.items()}
            arrays[key] = brk(arrays[key], 3)
            arrays = {k: v for k, v in arrays.items() if v is not None}
            calls = [
                lambda a=arrays: ReplayBuffer(a),
                lambda a=arrays: safe_trajectory_mask(a, 1.0),
            ]
            if base == "tabular":
                calls.append(lambda a=arrays: OfflineDataset.from_dict(a, SIZES))
            else:
                calls.append(lambda a=arrays: DSRLDataset.from_mapping(a))
            for fn in calls:
                n_named += isinstance(outcome(fn), NAMED)
    assert n_named > 100  # most breaks are caught as named errors, none escapes bare


def test_the_unbroken_inputs_pass():
    """Control: the bases the searches break are valid, so the searches test the breaks."""
    assert isinstance(outcome(lambda: OfflineDataset(**TABULAR, **SIZES)), OfflineDataset)
    assert isinstance(outcome(lambda: DSRLDataset.from_mapping(CONTINUOUS)), DSRLDataset)
    assert outcome(lambda: train(CFG, CONTINUOUS, 1, progress=False)).steps == 1
    assert outcome(lambda: train(CFG, TABULAR, 1, progress=False)).steps == 1
    m = outcome(lambda: TabularCMDP(**_valid_model_kwargs(3, 2, 2, 0)))
    assert isinstance(m, TabularCMDP)


# ------------------------------------------------------------------ negative controls
def test_control_outcome_reports_a_bare_exception_and_a_stray_warning():
    def raw_index():
        return np.zeros(3)[[5]]  # IndexError, as unvalidated code would raise

    with pytest.raises(BareException, match="IndexError"):
        outcome(raw_index)
    with pytest.raises(StrayWarning, match="RuntimeWarning"):
        outcome(lambda: np.log(np.zeros(1)))
    bad_gamma = {**_valid_model_kwargs(2, 2, 0, 0), "gamma": 2}
    assert isinstance(outcome(lambda: TabularCMDP(**bad_gamma)), InvalidCMDPError)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        documented = InfeasibleThresholdWarning("x")
        assert outcome(lambda: warnings.warn(documented, stacklevel=1)) is None


def test_control_the_model_search_finds_an_unvalidated_builder():
    """The search itself has power: a builder that indexes the arrays without validating
    them (as ``TabularCMDP`` did for ``c`` before it checked conversions) is caught."""

    def unvalidated(kw):
        def build():
            P = np.asarray(kw["P"], dtype=np.float64)
            return float(P[0, 0, 0] + np.asarray(kw["r"], dtype=np.float64)[0, 0])

        outcome(build)

    with pytest.raises(BareException):
        fuzz_models(unvalidated, max_examples=60)()

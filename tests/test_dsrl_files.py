"""DSRL's own files (``lexi_tabular.data.load_dsrl``) and unreadable dataset files.

A DSRL file is HDF5 with the seven DSRL arrays, continuous observations and actions, and no
tabular header; ``OfflineDataset.load`` points to ``load_dsrl`` for it. Every missing,
truncated or corrupt file is an ``InvalidDatasetError`` naming the file, for ``.h5`` and
``.npz`` alike, through both loaders.
"""

from __future__ import annotations

import json
import zipfile

import h5py
import numpy as np
import pytest
import torch

from lexi_deep import LexiSafeConfig, ReplayBuffer, train
from lexi_tabular import InvalidDatasetError, OfflineDataset, sample_dataset
from lexi_tabular.data import DSRLDataset, load_dsrl, uniform_behaviour
from lexi_tabular.generators import garnet

torch.set_num_threads(1)

N, OBS, ACT = 500, 3, 2


def dsrl_arrays(n=N, K=None, seed=0):
    """A DSRL-layout dataset: float32 observations and actions in [-1, 1], episodes of 50."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, OBS)).astype(np.float32)
    costs = rng.random(n) if K is None else rng.random((n, K))
    timeouts = np.zeros(n, bool)
    timeouts[49::50] = True
    return {
        "observations": obs,
        "actions": np.tanh(rng.normal(size=(n, ACT))).astype(np.float32),
        "rewards": rng.random(n).astype(np.float32),
        "costs": costs.astype(np.float32),
        "next_observations": np.roll(obs, -1, axis=0),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
    }


def write_h5(path, arrays, attrs=None):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
    return path


@pytest.fixture
def dsrl_h5(tmp_path):
    return write_h5(tmp_path / "dsrl.h5", dsrl_arrays(), {"env": "OfflineCarCircle-v0"})


@pytest.fixture
def tabular_files(tmp_path):
    m = garnet(6, 2, 2, K=1, gamma=0.9, rng=0)
    D = sample_dataset(m, uniform_behaviour(m), 60, mode="iid", rng=0)
    return D, [D.save(tmp_path / "tab.h5"), D.save(tmp_path / "tab.npz")]


# ------------------------------------------------------------------ DSRL files load and train
def test_a_dsrl_h5_trains_with_lexi_deep(dsrl_h5):
    ds = load_dsrl(dsrl_h5)
    assert isinstance(ds, DSRLDataset) and len(ds) == N and not ds.discrete
    assert ds.observations.shape == (N, OBS) and ds.actions.shape == (N, ACT)
    assert ds.costs.shape == (N,) and ds.n_costs == 1 and ds.timeouts.sum() == 10
    assert ds.metadata["attrs"] == {"env": "OfflineCarCircle-v0"}
    np.testing.assert_array_equal(ds["observations"], dsrl_arrays()["observations"])
    cfg = LexiSafeConfig(batch_size=64, hidden=16, kappa=(1.0,))
    res = train(cfg, load_dsrl(dsrl_h5), 200, progress=False, log_every=100)
    assert res.steps == 200 and len(res.history) == 2
    assert res.buffer.obs_dim == OBS and res.buffer.action_dim == ACT and not res.buffer.discrete
    assert all(np.isfinite(v) for row in res.history for v in row.values())


def test_several_costs_and_dsrl_column_shapes(tmp_path):
    arrays = dsrl_arrays(K=3)
    arrays["rewards"] = arrays["rewards"][:, None]  # DSRL squeezes (N, 1) rewards
    arrays["terminals"] = arrays["terminals"][:, None].astype(np.float32)
    ds = load_dsrl(write_h5(tmp_path / "k3.h5", arrays))
    assert ds.costs.shape == (N, 3) and ds.rewards.shape == (N,) and ds.terminals.dtype == bool
    assert ReplayBuffer(ds).cost.shape == (N, 3)
    one = dict(dsrl_arrays(), costs=dsrl_arrays()["costs"][:, None])
    assert load_dsrl(write_h5(tmp_path / "k1.h5", one)).costs.shape == (N,)


def test_a_dsrl_npz_with_json_metadata_and_extra_keys_loads(tmp_path):
    """The layout ``examples/pendulum_safe.py`` writes: extra per-episode keys and a JSON
    ``metadata`` string."""
    path = tmp_path / "d.npz"
    np.savez_compressed(
        path, **dsrl_arrays(), episode_noise=np.zeros(10), metadata=np.array(json.dumps({"a": 1}))
    )
    ds = load_dsrl(path)
    assert ds.metadata["file_metadata"] == {"a": 1}
    assert ds.metadata["ignored_keys"] == ["episode_noise"]


def test_offline_dataset_load_points_to_load_dsrl(dsrl_h5, tabular_files, tmp_path):
    with pytest.raises(InvalidDatasetError, match="DSRL-layout file.*load_dsrl") as err:
        OfflineDataset.load(dsrl_h5)
    assert err.value.args[0].startswith(str(dsrl_h5))
    npz = tmp_path / "dsrl.npz"
    np.savez(npz, **dsrl_arrays())
    with pytest.raises(InvalidDatasetError, match="load_dsrl"):
        OfflineDataset.load(npz)
    # Negative control: a tabular file still loads, and a tabular file without its header is
    # not mistaken for a DSRL one (it has states).
    D, paths = tabular_files
    for p in paths:
        assert len(OfflineDataset.load(p)) == len(D)
    bare = write_h5(tmp_path / "bare.h5", D.arrays())
    with pytest.raises(InvalidDatasetError, match="^header: missing") as err:
        OfflineDataset.load(bare)
    assert "load_dsrl" not in str(err.value)


BAD = [
    # (change to the arrays, the words the message must contain)
    (lambda a: a.pop("timeouts"), ["timeouts: missing", "DSRL"]),
    (lambda a: a.pop("costs"), ["costs: missing"]),
    (lambda a: a.update(rewards=a["rewards"][:-1]), ["rewards", "499 rows", "500"]),
    (lambda a: a["observations"].__setitem__((7, 1), np.nan), ["observations", "row 7", "NaN"]),
    (lambda a: a["actions"].__setitem__((3, 0), np.inf), ["actions", "row 3", "not finite"]),
    (lambda a: a["costs"].__setitem__(11, np.nan), ["costs", "row 11"]),
    (lambda a: a.update(next_observations=a["observations"][:, :2]), ["next_observations"]),
    (lambda a: a.update(observations=a["observations"][:, 0]), ["observations", "(N, obs_dim)"]),
    (lambda a: a.update(actions=a["actions"].astype("S8")), ["actions", "dtype"]),
    (lambda a: a.update(costs=np.ones((N, 2, 2))), ["costs", "shape"]),
    (lambda a: a["terminals"].__setitem__(0, True) or a.update(terminals=a["terminals"] * 2),
     ["terminals", "row 0", "0 or 1"]),
    (lambda a: a.update({k: v[:0] for k, v in a.items()}), ["empty"]),
]  # fmt: skip


@pytest.mark.parametrize("change,words", BAD, ids=[w[0] for _, w in BAD])
def test_load_dsrl_names_what_is_wrong(tmp_path, change, words):
    arrays = dsrl_arrays()
    change(arrays)
    path = write_h5(tmp_path / "bad.h5", arrays)
    with pytest.raises(InvalidDatasetError) as err:
        load_dsrl(path)
    for w in words:
        assert w in str(err.value), (w, str(err.value))
    assert str(path) in str(err.value)


def test_load_dsrl_accepts_the_unchanged_arrays(tmp_path):
    """Negative control of the table above: the arrays it breaks load as they are."""
    assert len(load_dsrl(write_h5(tmp_path / "good.h5", dsrl_arrays()))) == N


# ------------------------------------------------------------------ unreadable files
def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def _corrupt_middle(path):
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    return path


def _unreadable_files(tmp_path, D):
    """Files that cannot be read, of each kind, for each loader."""
    out = {}
    for suffix in (".h5", ".npz"):
        tab = D.save(tmp_path / f"tab{suffix}")
        out[f"truncated{suffix}"] = _truncate(tab)
        out[f"empty{suffix}"] = tmp_path / f"empty{suffix}"
        out[f"empty{suffix}"].write_bytes(b"")
        out[f"garbage{suffix}"] = tmp_path / f"garbage{suffix}"
        out[f"garbage{suffix}"].write_bytes(b"not a dataset at all\n" * 50)
        out[f"missing{suffix}"] = tmp_path / f"missing{suffix}"
    zpath = tmp_path / "zc.npz"
    np.savez_compressed(zpath, **dsrl_arrays(n=5000))
    out["corrupt_member.npz"] = _corrupt_middle(zpath)
    out["directory.h5"] = tmp_path / "adir.h5"
    out["directory.h5"].mkdir()
    return out


@pytest.mark.parametrize("loader", ["OfflineDataset.load", "load_dsrl"])
def test_unreadable_files_are_invalid_dataset_errors_naming_the_file(tmp_path, loader, small_D):
    load = OfflineDataset.load if loader == "OfflineDataset.load" else load_dsrl
    for name, path in _unreadable_files(tmp_path, small_D).items():
        with pytest.raises(InvalidDatasetError) as err:
            load(path)
        msg = str(err.value)
        assert msg.startswith(str(path)), (name, msg)
        want = "no such file" if name.startswith("missing") else "cannot be read as"
        assert want in msg, (name, msg)


def test_the_unreadable_files_are_readable_before_they_are_broken(tmp_path, small_D):
    """Negative control: the same files, intact, load."""
    for suffix in (".h5", ".npz"):
        assert len(OfflineDataset.load(small_D.save(tmp_path / f"ok{suffix}"))) == len(small_D)
    zpath = tmp_path / "zc.npz"
    np.savez_compressed(zpath, **dsrl_arrays(n=5000))
    assert len(load_dsrl(zpath)) == 5000
    with zipfile.ZipFile(zpath) as z:  # and the corruption above does hit a member
        assert z.testzip() is None


def test_wrong_suffix_and_hdf5_groups(tmp_path):
    with pytest.raises(InvalidDatasetError, match="suffix"):
        load_dsrl(tmp_path / "d.csv")
    path = tmp_path / "g.h5"
    with h5py.File(path, "w") as f:
        f.create_group("observations")
    with pytest.raises(InvalidDatasetError, match="group"):
        OfflineDataset.load(path)


@pytest.fixture
def small_D():
    m = garnet(6, 2, 2, K=1, gamma=0.9, rng=0)
    return sample_dataset(m, uniform_behaviour(m), 2000, mode="iid", rng=0)

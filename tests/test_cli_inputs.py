"""``lexisafe`` on the inputs a new user gets wrong, through the command line entry
(``proofs_check.cli.main``; a subprocess where a pipe is the point): each bad input exits 2
with a one-line message that names what was wrong and what to do; the dataset's model (gamma,
kappa) carries from ``train`` to ``evaluate``.

The datasets are tiny (a garnet with 8 states) and every run trains a few steps.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lexi_deep import ALGORITHMS, LexiSafeConfig, ReplayBuffer
from lexi_deep.training import check_kappa_on_data
from lexi_tabular import (
    DSRLDataset,
    InfeasibleThresholdWarning,
    OfflineDataset,
    dataset_layout,
    garnet,
    load_dataset_file,
    sample_dataset,
    save_cmdp,
    uniform_policy,
)
from lexi_tabular.data import DSRL_KEYS
from lexi_tabular.data.files import read_arrays, write_arrays
from proofs_check.cli import ALGORITHM_HELP, BROKEN_PIPE_EXIT, main

torch.set_num_threads(1)

#: A few steps of a small network: enough to write a checkpoint.
FAST = ["--steps", "10", "--batch-size", "32", "--hidden", "8", "--quiet"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The model ``m.npz`` (gamma 0.9, kappa 4.5), its iid and trajectory datasets (which
    record both), the same iid data from the model without thresholds (no kappa recorded),
    and a model of another size."""
    d = tmp_path_factory.mktemp("cli_inputs")
    m = garnet(8, 3, 3, K=1, gamma=0.9, rng=0).with_thresholds([4.5])
    save_cmdp(m, d / "m.npz")
    save_cmdp(garnet(5, 3, 3, K=1, gamma=0.9, rng=0).with_thresholds([4.5]), d / "m5.npz")
    pi = uniform_policy(m)
    sample_dataset(m, pi, 1000, mode="iid", rng=1).save(d / "iid.npz")
    sample_dataset(m, pi, 1000, mode="trajectories", rng=1).save(d / "traj.npz")
    m0 = m.with_thresholds([np.inf])
    sample_dataset(m0, pi, 1000, mode="iid", rng=1).save(d / "nokappa.npz")
    return d


def bad_action_file(files: Path, out: Path, suffix: str) -> Path:
    """The iid dataset with ``actions[5] = 7`` where A = 3, as ``.npz`` or ``.h5``."""
    data, header = read_arrays(files / "iid.npz")
    data = {k: np.array(v) for k, v in data.items()}
    data["actions"][5] = 7
    return write_arrays(out / f"bad_action.{suffix}", data, header)


def run(argv, capsys):
    """``main(argv)``'s exit status and its stdout and stderr."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def warned(caplog) -> str:
    """The warnings the command logged (in-process, logging goes to pytest's handler, not
    to stderr), one per line; cleared for the next command."""
    text = "\n".join(r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    caplog.clear()
    return text


def one_error_line(err: str) -> str:
    """The ``lexisafe COMMAND: ...`` line of stderr (warnings may come before it)."""
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("lexisafe ")]
    assert len(lines) == 1, err
    return lines[0]


# ---------------------------------------------------------------------------- loading
@pytest.mark.parametrize("suffix", ["npz", "h5"])
def test_a_tabular_file_with_an_out_of_range_action_is_an_error_not_a_dsrl_file(
    files, tmp_path, capsys, suffix
):
    """The misread: the tabular loader rejects action 7 (A = 3), and the file is not read
    again by ``load_dsrl`` (which took it as continuous data with obs_dim = 1)."""
    bad = bad_action_file(files, tmp_path, suffix)
    assert dataset_layout(bad) == "tabular"
    rc, out, err = run(["train", "--dataset", bad, *FAST, "--out", tmp_path / "run"], capsys)
    assert rc == 2, out
    line = one_error_line(err)
    assert "tabular layout" in line and "actions: row 5 = 7 out of range [0, 3)" in line
    assert not (tmp_path / "run").exists()


def dsrl_file(files: Path, tmp_path: Path) -> Path:
    """The iid dataset's seven DSRL arrays alone (no states, no header): a DSRL-layout file."""
    D = OfflineDataset.load(files / "iid.npz")
    np.savez(tmp_path / "dsrl.npz", **{k: getattr(D, k) for k in DSRL_KEYS})
    return tmp_path / "dsrl.npz"


def test_layout_names_the_loader(files, tmp_path, capsys):
    """``dataset_layout`` reads the keys: a tabular file is tabular, a DSRL file DSRL;
    ``--layout tabular`` on a DSRL file says so."""
    dsrl = dsrl_file(files, tmp_path)
    assert dataset_layout(files / "iid.npz") == "tabular"
    assert dataset_layout(dsrl) == "dsrl"
    assert isinstance(load_dataset_file(dsrl), DSRLDataset)
    assert isinstance(load_dataset_file(files / "iid.npz"), OfflineDataset)
    rc, _, err = run(["train", "--dataset", dsrl, "--layout", "tabular", *FAST], capsys)
    assert rc == 2
    line = one_error_line(err)
    assert "--layout tabular; its keys name dsrl" in line and "load_dsrl" in line


def test_support_of_a_dsrl_file_is_named(files, tmp_path, capsys):
    dsrl = dsrl_file(files, tmp_path)
    rc, _, err = run(["solve", files / "m.npz", "--support-of", dsrl], capsys)
    assert rc == 2
    assert "--support-of" in one_error_line(err) and "needs a tabular dataset" in err


@pytest.fixture(scope="module")
def trained(files, tmp_path_factory):
    """A run of ``lexisafe train`` on the iid dataset, flags left to the metadata."""
    out = tmp_path_factory.mktemp("trained")
    assert main(["train", "--dataset", str(files / "iid.npz"), *FAST, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def broken(files, tmp_path_factory):
    """Files a user may pass by mistake: truncated, text, other suffixes, a DSRL-layout file
    without ``rewards``."""
    d = tmp_path_factory.mktemp("broken")
    (d / "truncated.npz").write_bytes((files / "iid.npz").read_bytes()[:300])
    (d / "text.h5").write_text("hello\n")
    (d / "d.csv").write_bytes((files / "iid.npz").read_bytes())
    np.save(d / "arr.npy", np.zeros(3))
    D = OfflineDataset.load(files / "iid.npz")
    np.savez(d / "norewards.npz", **{k: getattr(D, k) for k in DSRL_KEYS if k != "rewards"})
    return d


#: ``(argv, words in the one error line)``: ``{f}`` is the good files' folder, ``{b}`` the
#: broken ones', ``{r}`` a run trained on ``{f}/iid.npz``. Each exits 2 before training.
BAD_INPUTS = [
    (["train", "--dataset", "{b}/truncated.npz"], "truncated, corrupt or not an .npz"),
    (["train", "--dataset", "{b}/text.h5"], "cannot be read as HDF5"),
    (["train", "--dataset", "{b}/d.csv"], "expected a .npz, .h5 or .hdf5 suffix"),
    (["train", "--dataset", "{b}/arr.npy"], "expected a .npz, .h5 or .hdf5 suffix"),
    (["train", "--dataset", "{b}/norewards.npz"], "dsrl layout: rewards: missing"),
    (["train", "--dataset", "{f}/iid.npz", "--kappa", "1", "2"], "give one kappa per cost"),
    (["train", "--dataset", "{f}/iid.npz", "--steps", "-3"], "steps = -3"),
    (["train", "--dataset", "{f}/iid.npz", "--batch-size", "0"], "batch_size = 0"),
    (
        ["train", "--dataset", "{f}/iid.npz", "--algo", "weighted_iql", "--cost-weights", "1", "2"],
        "cost_weights",
    ),
    (
        ["train", "--dataset", "{f}/traj.npz", "--algo", "bc_safe", "--kappa-episode", "1", "2"],
        "one budget per cost",
    ),
    (["solve", "{f}/iid.npz"], "not written by save_cmdp"),
    (["solve", "{f}/m.npz", "--kappa", "1", "2"], "kappa"),
    (["solve", "{f}/m.npz", "--order", "3"], "cost index 3 does not exist"),
    (["solve", "{f}/m.npz", "--support-of", "{b}/truncated.npz"], "--support-of"),
    (["evaluate", "--checkpoint", "{b}/missing.pt", "--cmdp", "{f}/m.npz"], "no such"),
    (["evaluate", "--checkpoint", "{f}/m.npz", "--cmdp", "{f}/m.npz"], "not a checkpoint"),
    (
        ["evaluate", "--checkpoint", "{r}/checkpoint.pt", "--cmdp", "{f}/m.npz"]
        + ["--behaviour-of", "{b}/text.h5"],
        "--behaviour-of",
    ),
    (["verdicts", "--claim", "no.such.claim"], "unknown claim"),
]


@pytest.mark.parametrize("argv, words", BAD_INPUTS, ids=[" ".join(a[1:]) for a, _ in BAD_INPUTS])
def test_a_bad_input_exits_2_with_one_named_line(
    files, broken, trained, tmp_path, capsys, argv, words
):
    argv = [a.format(f=files, b=broken, r=trained) for a in argv]
    if argv[0] == "train":  # the case's own options last, so that they win
        argv = ["train", *FAST, "--out", str(tmp_path / "run"), *argv[1:]]
    rc, _, err = run(argv, capsys)
    assert rc == 2
    line = one_error_line(err)
    assert words in line
    assert "Traceback" not in err


# ---------------------------------------------------------------------------- one model
def test_train_then_evaluate_needs_no_flags_and_reports_one_model(files, tmp_path, capsys, caplog):
    """gamma and kappa come from the dataset's metadata; evaluate prints them beside the
    model's, and warns about nothing."""
    out = tmp_path / "run"
    rc, stdout, err = run(["train", "--dataset", files / "iid.npz", *FAST, "--out", out], capsys)
    assert rc == 0, err
    assert "gamma = 0.9 and kappa = [4.5] from the dataset's metadata" in stdout
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["gamma"] == 0.9 and cfg["kappa"] == [4.5]
    assert warned(caplog) == ""
    rc, stdout, err = run(
        ["evaluate", "--checkpoint", out / "checkpoint.pt", "--cmdp", files / "m.npz"], capsys
    )
    assert rc == 0, err
    assert "model: gamma = 0.9, kappa = [4.5]; trained with gamma = 0.9, kappa = [4.5]" in stdout
    assert warned(caplog) == ""
    rc, stdout, _ = run(
        ["evaluate", "--checkpoint", out / "checkpoint.pt", "--cmdp", files / "m.npz", "--json"],
        capsys,
    )
    ev = json.loads(stdout)
    assert ev["model"] == {"gamma": 0.9, "kappa": [4.5]}
    assert ev["trained"] == {"gamma": 0.9, "kappa": [4.5]}


def test_train_warns_when_given_values_differ_and_evaluate_names_both(
    files, tmp_path, capsys, caplog
):
    out = tmp_path / "run"
    argv = ["train", "--dataset", files / "iid.npz", "--gamma", "0.95", "--kappa", "6"]
    rc, _, err = run([*argv, *FAST, "--out", out], capsys)
    assert rc == 0, err
    log = warned(caplog)
    assert "--gamma 0.95 differs from the dataset's gamma 0.9" in log
    assert "--kappa [6] differs from the dataset's kappa [4.5]" in log
    rc, stdout, err = run(
        ["evaluate", "--checkpoint", out / "checkpoint.pt", "--cmdp", files / "m.npz"], capsys
    )
    assert rc == 0
    assert "trained with gamma = 0.95, kappa = [6]" in stdout
    log = warned(caplog)
    assert "the checkpoint was trained with gamma = 0.95, kappa = [6]; the model has " in log
    assert "gamma = 0.9, kappa = [4.5]" in log


def test_a_default_kappa_that_cannot_be_met_is_an_error_naming_the_least_value(
    files, tmp_path, capsys
):
    """No kappa on the command line nor in the metadata: the default 1.0 is below the least
    achievable value (the one ``check_kappa_on_data`` solves for), an error unless
    ``--relax``."""
    D = OfflineDataset.load(files / "nokappa.npz")
    with pytest.warns(InfeasibleThresholdWarning):
        [(_, _, least)] = check_kappa_on_data(
            LexiSafeConfig(gamma=0.9, kappa=(1.0,)), D, ReplayBuffer(D)
        )
    out = tmp_path / "run"
    argv = ["train", "--dataset", files / "nokappa.npz", *FAST, "--out", out]
    rc, _, err = run(argv, capsys)
    assert rc == 2
    line = one_error_line(err)
    assert f"least achievable {least:.6g}" in line and "--relax" in line
    assert not (out / "checkpoint.pt").exists()
    with pytest.warns(InfeasibleThresholdWarning, match="least achievable"):
        rc, _, err = run([*argv, "--relax"], capsys)
    assert rc == 0 and (out / "checkpoint.pt").exists()


# ---------------------------------------------------------------------------- the user's terms
def test_bc_safe_on_iid_data_says_it_has_no_episodes(files, tmp_path, capsys):
    rc, _, err = run(["train", "--dataset", files / "iid.npz", "--algo", "bc_safe", *FAST], capsys)
    assert rc == 2
    line = one_error_line(err)
    assert "iid data has no episodes" in line and "--kappa-episode" in line
    assert "trajectory dataset" in line and "row mask" not in line
    # on trajectory data, a budget no episode meets names the least episode cost sum
    rc, _, err = run(
        ["train", "--dataset", files / "traj.npz", "--algo", "bc_safe", "--kappa-episode", "-1"]
        + FAST,
        capsys,
    )
    assert rc == 2
    assert "no episode's cost sum is within kappa_episode = [-1]" in one_error_line(err)


@pytest.mark.parametrize("content", [b"hello world\n", b"a\nb\n", b""])
def test_a_text_file_is_not_a_checkpoint(files, tmp_path, capsys, content):
    ck = tmp_path / "checkpoint.pt"
    ck.write_bytes(content)
    rc, _, err = run(["evaluate", "--checkpoint", ck, "--cmdp", files / "m.npz"], capsys)
    assert rc == 2
    line = one_error_line(err)
    assert "not a checkpoint" in line and "Error" not in line


def test_a_checkpoint_of_another_model_is_named(files, trained, capsys):
    rc, _, err = run(
        ["evaluate", "--checkpoint", trained / "checkpoint.pt", "--cmdp", files / "m5.npz"],
        capsys,
    )
    assert rc == 2
    line = one_error_line(err)
    assert "maps observations of width 8 to 3 actions" in line
    assert "5 one-hot states and 3 actions" in line and "state_dict" not in line


def test_a_closed_pipe_exits_quietly(files):
    """``lexisafe solve --json | head``: the reader is gone before the output is written."""
    p = subprocess.Popen(
        [sys.executable, "-m", "proofs_check", "solve", str(files / "m.npz"), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=Path(__file__).resolve().parents[1],
    )
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == BROKEN_PIPE_EXIT, err
    assert err == ""


def test_train_help_lists_every_algorithm_with_a_line(capsys):
    assert set(ALGORITHM_HELP) == set(ALGORITHMS)
    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ALGORITHMS:
        [line] = [ln for ln in out.splitlines() if ln.split()[:1] == [name]]
        assert ALGORITHM_HELP[name] in line

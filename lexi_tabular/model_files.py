"""A ``TabularCMDP`` as a file: ``save_cmdp(cmdp, path)`` / ``load_cmdp(path)`` (``.npz``).

The file holds every field of the model: ``P`` dense ``(S, A, S)`` or as the three arrays of
its CSR ``(S*A, S)`` form, ``r``, ``c``, ``gamma``, ``d0``, ``kappa``, the bounds, the names,
``terminal`` and ``info`` (JSON). Loading builds the model through ``TabularCMDP``, so a
file is validated like any other input; it reads no pickled objects
(``allow_pickle=False``). A file that is not such a model raises ``InvalidCMDPError``
naming the file and what is wrong.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from .cmdp import TabularCMDP
from .errors import InvalidCMDPError

__all__ = ["save_cmdp", "load_cmdp", "CMDP_FORMAT"]

#: The ``format`` entry of a model file.
CMDP_FORMAT = "lexisafe-cmdp-1"


def save_cmdp(cmdp: TabularCMDP, path: str | Path) -> Path:
    """Write ``cmdp`` to ``path`` (``.npz`` is appended if missing); returns the path."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    arrays: dict[str, Any] = {
        "r": cmdp.r,
        "c": cmdp.c,
        "d0": cmdp.d0,
        "kappa": cmdp.kappa,
        "gamma": np.array(cmdp.gamma),
    }
    if cmdp.is_sparse:
        P = sp.csr_matrix(cmdp.P)
        arrays.update(P_data=P.data, P_indices=P.indices, P_indptr=P.indptr)
    else:
        arrays["P"] = np.asarray(cmdp.P)
    if cmdp.terminal is not None:
        arrays["terminal"] = cmdp.terminal
    meta = {
        "format": CMDP_FORMAT,
        "r_bound": cmdp.r_bound,
        "c_bound": cmdp.c_bound,
        "state_names": None if cmdp.state_names is None else list(cmdp.state_names),
        "action_names": None if cmdp.action_names is None else list(cmdp.action_names),
        "cost_names": None if cmdp.cost_names is None else list(cmdp.cost_names),
        "info": cmdp.info,
    }
    arrays["meta"] = np.array(json.dumps(meta, default=_jsonable))
    np.savez_compressed(path, **arrays)
    return path


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def load_cmdp(path: str | Path) -> TabularCMDP:
    """Read a model written by ``save_cmdp``.

    Raises:
        InvalidCMDPError: the file is missing, truncated, not a model file, or its arrays
            do not make a valid ``TabularCMDP`` (the message names the file).
    """
    path = Path(path)
    if not path.exists():
        raise InvalidCMDPError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise InvalidCMDPError(
            f"{path}: not a readable .npz model file ({type(exc).__name__}: {exc})"
        ) from None
    try:
        meta = json.loads(str(data["meta"]))
    except (KeyError, json.JSONDecodeError):
        raise InvalidCMDPError(f"{path}: no model header (not written by save_cmdp)") from None
    if meta.get("format") != CMDP_FORMAT:
        raise InvalidCMDPError(f"{path}: format {meta.get('format')!r}, expected {CMDP_FORMAT!r}")
    missing = [k for k in ("r", "c", "d0", "kappa", "gamma") if k not in data]
    if "P" not in data and not all(k in data for k in ("P_data", "P_indices", "P_indptr")):
        missing.append("P")
    if missing:
        raise InvalidCMDPError(f"{path}: missing array(s) {missing}")
    r = data["r"]
    if "P" in data:
        P = data["P"]
    else:
        S, A = r.shape
        P = sp.csr_matrix((data["P_data"], data["P_indices"], data["P_indptr"]), shape=(S * A, S))
    try:
        return TabularCMDP(
            P=P,
            r=r,
            c=data["c"],
            gamma=float(data["gamma"]),
            d0=data["d0"],
            kappa=data["kappa"],
            r_bound=meta.get("r_bound"),
            c_bound=meta.get("c_bound"),
            state_names=meta.get("state_names"),
            action_names=meta.get("action_names"),
            cost_names=meta.get("cost_names"),
            terminal=data.get("terminal"),
            info=meta.get("info") or {},
        )
    except InvalidCMDPError as exc:
        raise InvalidCMDPError(f"{path}: {exc}") from None

"""The dataset file formats: ``.npz`` and HDF5 (``.h5``/``.hdf5``, the DSRL container).

A file holds every array under its key and one JSON header string (sizes and metadata):
the ``.npz`` entry ``__header__``, or the HDF5 root attribute ``header``. Both round-trip
exactly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SUFFIXES", "write_arrays", "read_arrays"]

#: The file suffixes understood, by format.
SUFFIXES = {"npz": (".npz",), "hdf5": (".h5", ".hdf5")}


def write_arrays(path: str | Path, arrays: dict[str, np.ndarray], header: str) -> Path:
    """Write ``arrays`` and the JSON ``header`` to ``path`` (format chosen by the suffix)."""
    path = Path(path)
    if path.suffix in SUFFIXES["npz"]:
        np.savez(path, __header__=np.array(header), **arrays)
    elif path.suffix in SUFFIXES["hdf5"]:
        import h5py

        with h5py.File(path, "w") as f:
            for k, v in arrays.items():
                f.create_dataset(k, data=v)
            f.attrs["header"] = header
    else:
        raise ValueError(f"path {path}: expected a .npz or .h5 suffix")
    return path


def read_arrays(path: str | Path) -> tuple[dict[str, np.ndarray], Any]:
    """``(arrays, header)`` from a file written by ``write_arrays`` (header ``None`` if absent)."""
    path = Path(path)
    if path.suffix in SUFFIXES["npz"]:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
        header = data.pop("__header__", None)
        header = None if header is None else str(header)
    elif path.suffix in SUFFIXES["hdf5"]:
        import h5py

        with h5py.File(path, "r") as f:
            data = {k: f[k][()] for k in f.keys()}
            header = f.attrs.get("header")
    else:
        raise ValueError(f"path {path}: expected a .npz or .h5 suffix")
    return data, header

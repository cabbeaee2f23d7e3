"""The dataset file formats: ``.npz`` and HDF5 (``.h5``/``.hdf5``, the DSRL container).

A file holds every array under its key and one JSON header string (sizes and metadata):
the ``.npz`` entry ``__header__``, or the HDF5 root attribute ``header``. Both round-trip
exactly. DSRL's own files are HDF5 files with the seven DSRL arrays and no header
(``lexi_tabular.data.dsrl``).

Reading never lets a file's own failure escape as a bare library exception: a missing,
truncated or corrupt file (h5py's ``OSError``, ``zipfile.BadZipFile``, ``EOFError``,
numpy's ``ValueError``, ``zlib.error``, ...) is an ``InvalidDatasetError`` that names the
file and what went wrong.
"""

from __future__ import annotations

import contextlib
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidDatasetError

__all__ = ["SUFFIXES", "write_arrays", "read_arrays", "read_file_arrays", "file_keys"]

#: The file suffixes understood, by format.
SUFFIXES = {"npz": (".npz",), "hdf5": (".h5", ".hdf5")}

#: What numpy, zipfile and h5py raise on a missing, truncated or corrupt file.
_READ_ERRORS = (
    OSError,
    EOFError,
    ValueError,
    KeyError,
    RuntimeError,
    TypeError,
    zipfile.BadZipFile,
    zlib.error,
)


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


def _unreadable(path: Path, kind: str, exc: BaseException) -> InvalidDatasetError:
    cls = type(exc)
    name = cls.__name__ if cls.__module__ == "builtins" else f"{cls.__module__}.{cls.__name__}"
    cause = f"({name}: {str(exc)[:200]})"
    if isinstance(exc, FileNotFoundError):
        return InvalidDatasetError(f"{path}: no such file {cause}")
    return InvalidDatasetError(
        f"{path}: cannot be read as {kind} {cause}; the file is truncated, corrupt or not {kind}"
    )


def _h5_datasets(f: Any, nested: bool) -> dict[str, np.ndarray]:
    """Every dataset of an open HDF5 file by name (``"group/name"`` below the root when
    ``nested``, as DSRL's ``get_keys`` reads them; else the root's datasets, and a group
    there is an error)."""
    import h5py

    out: dict[str, np.ndarray] = {}
    if nested:
        names: list[str] = []
        f.visititems(
            lambda name, item: names.append(name) if isinstance(item, h5py.Dataset) else None
        )
    else:
        names = list(f.keys())
    for k in names:
        item = f[k]
        if not isinstance(item, h5py.Dataset):
            raise InvalidDatasetError(f"{k}: an HDF5 group, not an array")
        out[k] = item[()]
    return out


def read_file_arrays(
    path: str | Path, *, nested: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, attrs)`` of a ``.npz`` or HDF5 file: every array by its key, and the HDF5
    root attributes (``{}`` for ``.npz``). ``nested``: HDF5 datasets inside groups too.

    Raises:
        InvalidDatasetError: an unknown suffix, or a missing, truncated or corrupt file
            (names the file and the underlying error).
    """
    with _opened(path) as (kind, f):
        if kind == "npz":
            return {k: f[k] for k in f.files}, {}
        return _h5_datasets(f, nested), {k: f.attrs[k] for k in f.attrs.keys()}


@contextlib.contextmanager
def _opened(path: str | Path) -> Iterator[tuple[str, Any]]:
    """``("npz", NpzFile)`` or ``("hdf5", h5py.File)`` of ``path``, open for reading inside
    the ``with``; a missing, truncated or corrupt file (on opening or while read inside the
    block) or an unknown suffix is an ``InvalidDatasetError`` naming the file."""
    path = Path(path)
    if path.suffix in SUFFIXES["npz"]:
        try:
            # The file handle is ours, so an archive that fails to open is still closed.
            with open(path, "rb") as fh:
                f = np.load(fh, allow_pickle=False)
                if not hasattr(f, "files"):
                    raise InvalidDatasetError(f"{path}: a single .npy array, not an .npz archive")
                with f:
                    yield "npz", f
        except InvalidDatasetError:
            raise
        except _READ_ERRORS as exc:
            raise _unreadable(path, "an .npz archive", exc) from exc
        return
    if path.suffix in SUFFIXES["hdf5"]:
        import h5py

        try:
            with h5py.File(path, "r") as f:
                yield "hdf5", f
        except InvalidDatasetError:
            raise
        except _READ_ERRORS as exc:
            raise _unreadable(path, "HDF5", exc) from exc
        return
    raise InvalidDatasetError(f"{path}: expected a .npz, .h5 or .hdf5 suffix")


def file_keys(path: str | Path) -> tuple[set[str], bool]:
    """``(keys, has_header)`` of a ``.npz`` or HDF5 file without reading its arrays: the
    array names (HDF5: inside groups too, ``"group/name"``) and whether it carries the JSON
    header ``write_arrays`` writes (the ``.npz`` entry ``__header__``, the HDF5 attribute
    ``header``).

    Raises:
        InvalidDatasetError: as :func:`read_file_arrays`.
    """
    with _opened(path) as (kind, f):
        if kind == "npz":
            keys = set(f.files)
            return keys - {"__header__"}, "__header__" in keys
        import h5py

        names: list[str] = []
        f.visititems(
            lambda name, item: names.append(name) if isinstance(item, h5py.Dataset) else None
        )
        return set(names), "header" in f.attrs


def read_arrays(path: str | Path) -> tuple[dict[str, np.ndarray], Any]:
    """``(arrays, header)`` from a file written by ``write_arrays`` (header ``None`` if absent).

    Raises:
        InvalidDatasetError: as :func:`read_file_arrays`.
    """
    data, attrs = read_file_arrays(path)
    if Path(path).suffix in SUFFIXES["npz"]:
        header = data.pop("__header__", None)
        header = None if header is None else str(header)
    else:
        header = attrs.get("header")
        if isinstance(header, bytes):
            header = header.decode("utf-8", errors="replace")
    return data, header

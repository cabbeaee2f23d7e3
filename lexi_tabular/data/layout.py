"""Which loader reads a dataset file: ``dataset_layout`` and ``load_dataset_file``.

A dataset file is in one of two layouts (``LAYOUTS``):

- ``"tabular"``: written by ``OfflineDataset.save``: the DSRL arrays plus the integer
  ``states`` / ``next_states`` and a JSON header (sizes, metadata); read by
  ``OfflineDataset.load``;
- ``"dsrl"``: DSRL's own layout (the seven DSRL arrays, continuous observations, no tabular
  header); read by ``load_dsrl``.

The layout is named by the file's keys: ``states``, ``next_states`` or the header make it
tabular, anything else is read as DSRL (whose loader names a missing key). A file is read by
the loader of its layout and by no other: a tabular file that fails validation (an action
outside ``[0, A)``, a state outside ``[0, S)``, ...) is an error naming the row and the rule,
never read again as DSRL (where its integer states would pass as one-dimensional continuous
observations).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import InvalidDatasetError
from .dataset import OfflineDataset
from .dsrl import DSRLDataset, load_dsrl
from .files import file_keys

__all__ = ["LAYOUTS", "dataset_layout", "load_dataset_file"]

#: The dataset file layouts, by the loader that reads them (module docstring).
LAYOUTS = ("tabular", "dsrl")

#: The keys only a tabular file holds.
_TABULAR_KEYS = frozenset({"states", "next_states"})


def dataset_layout(path: str | Path) -> str:
    """``"tabular"`` when the file at ``path`` holds ``states``, ``next_states`` or the
    tabular header, else ``"dsrl"`` (module docstring). Reads the keys, not the arrays.

    Raises:
        InvalidDatasetError: a missing, truncated or corrupt file, or an unknown suffix.
    """
    keys, has_header = file_keys(path)
    return "tabular" if has_header or keys & _TABULAR_KEYS else "dsrl"


def load_dataset_file(path: str | Path, layout: str | None = None) -> OfflineDataset | DSRLDataset:
    """The dataset at ``path``, read by the loader of ``layout`` (one of ``LAYOUTS``;
    default: ``dataset_layout(path)``): an ``OfflineDataset`` or a ``DSRLDataset``.

    Raises:
        ValueError: an unknown ``layout``.
        InvalidDatasetError: the file cannot be read, or fails its layout's validation
            (the message starts with the layout, then the key, row and rule).
    """
    if layout is None:
        layout = dataset_layout(path)
    if layout not in LAYOUTS:
        raise ValueError(f"layout = {layout!r}: expected one of {LAYOUTS}")
    loader: Any = OfflineDataset.load if layout == "tabular" else load_dsrl
    try:
        return loader(path)
    except InvalidDatasetError as exc:
        raise InvalidDatasetError(f"{layout} layout: {exc}") from exc

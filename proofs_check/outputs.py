"""Where the ledger writes what it measures: a results directory the caller chooses, and the
tracked files only when asked for.

Every file a check writes (the rate claims' evidence JSON, plots and run tables under
``rates/<profile>/``, counterexamples found by a search) goes under :func:`results_dir`:

* ``LEXISAFE_WRITE_RESULTS=1`` (``lexisafe verdicts --write-results``, ``lexisafe report
  --write-results``): the tracked ``proofs_check/results/``, to refresh the committed
  evidence;
* else ``$LEXISAFE_RESULTS`` if set (``lexisafe report --out DIR`` sets it to
  ``DIR/results`` for its run);
* else :func:`default_results_dir`, a cache directory outside the repository
  (``$XDG_CACHE_HOME/lexisafe/results``, ``~/.cache/lexisafe/results`` when unset), so that
  ``pytest proofs_check/`` and ``lexisafe verdicts`` leave the working tree as it was.

Counterexamples keep their own switch: the tracked ``proofs_check/counterexamples/<id>.json``
is written only with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1`` (``lexisafe counterexamples
--write``); otherwise a counterexample a search finds is written to
``results_dir()/counterexamples/<id>.json``. The stored (tracked) ones are what every run
reads and re-checks.

Names of evidence: a check's measurement names a file it wrote by its tracked twin
(``proofs_check/results/<rel>``) when that exists (:func:`evidence_name`: the recorded
evidence a reader of the repository finds, the same whatever directory the measurement ran
in; under the derandomized ``ci`` profile a run writes the same bytes, ``test_results.py``
compares them), otherwise by the path written. A verdict row names the file this run wrote
in its results directory of the moment, with the committed file beside it
(:func:`evidence_row`: ``<written> (committed: <tracked>)``; the tracked name alone when
the run wrote the tracked place); a measurement cached in the process from another results
directory has its file copied into the current one first, so a row depends on the results
directory, never on the order of a session. Writes are atomic (a temporary file renamed
into place), so processes that share a directory never read a half-written file.

The variables travel to dask workers with every task (``engine``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = [
    "RESULTS_ENV",
    "WRITE_RESULTS_ENV",
    "WRITE_COUNTEREXAMPLES_ENV",
    "ENV_VARS",
    "TRACKED_RESULTS",
    "TRACKED_COUNTEREXAMPLES",
    "REPO_ROOT",
    "write_tracked",
    "write_counterexamples",
    "default_results_dir",
    "results_dir",
    "output_path",
    "counterexample_path",
    "tracked_twin",
    "evidence_name",
    "evidence_row",
    "evidence_paths",
    "rel_path",
    "atomic_write_text",
    "atomic_write_bytes",
]

#: The results directory of a plain run (default: :func:`default_results_dir`).
RESULTS_ENV = "LEXISAFE_RESULTS"
#: ``1``: write the tracked ``proofs_check/results/`` instead.
WRITE_RESULTS_ENV = "LEXISAFE_WRITE_RESULTS"
#: ``1``: (re)write the tracked ``proofs_check/counterexamples/``.
WRITE_COUNTEREXAMPLES_ENV = "LEXISAFE_WRITE_COUNTEREXAMPLES"
#: The variables that decide where files go (forwarded to every task by ``engine``).
ENV_VARS = (RESULTS_ENV, WRITE_RESULTS_ENV, WRITE_COUNTEREXAMPLES_ENV)

PACKAGE = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE.parent
#: The committed evidence (rate claims) and the committed counterexamples.
TRACKED_RESULTS = PACKAGE / "results"
TRACKED_COUNTEREXAMPLES = PACKAGE / "counterexamples"


def write_tracked() -> bool:
    """Whether ``LEXISAFE_WRITE_RESULTS=1``: files go to the tracked ``proofs_check/results/``."""
    return os.environ.get(WRITE_RESULTS_ENV) == "1"


def write_counterexamples() -> bool:
    """Whether ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``: found counterexamples replace the
    tracked ``proofs_check/counterexamples/<id>.json``."""
    return os.environ.get(WRITE_COUNTEREXAMPLES_ENV) == "1"


def default_results_dir() -> Path:
    """``$XDG_CACHE_HOME/lexisafe/results`` (``~/.cache/...``); the system temporary
    directory's ``lexisafe-results-<uid>`` if there is no home directory."""
    base = os.environ.get("XDG_CACHE_HOME")
    if base:
        return Path(base) / "lexisafe" / "results"
    try:
        return Path.home() / ".cache" / "lexisafe" / "results"
    except RuntimeError:  # no home directory
        uid = os.getuid() if hasattr(os, "getuid") else "user"
        return Path(tempfile.gettempdir()) / f"lexisafe-results-{uid}"


def _run_dir() -> Path:
    env = os.environ.get(RESULTS_ENV)
    return Path(env).expanduser().resolve() if env else default_results_dir()


def results_dir() -> Path:
    """Where this process writes results now (module docstring)."""
    return TRACKED_RESULTS if write_tracked() else _run_dir()


def output_path(rel: str | Path) -> Path:
    """``results_dir() / rel`` with its parent directory created."""
    p = results_dir() / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def counterexample_path(name: str, tracked_dir: Path | None = None) -> Path:
    """Where a found counterexample ``<name>.json`` is written: in ``tracked_dir`` (default
    ``proofs_check/counterexamples``) with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``; else in the
    run's directory (``$LEXISAFE_RESULTS`` or the default; ``LEXISAFE_WRITE_RESULTS`` does not
    make it tracked), under the same relative place (``counterexamples/``,
    ``rates/counterexamples/``)."""
    tracked = TRACKED_COUNTEREXAMPLES if tracked_dir is None else Path(tracked_dir).resolve()
    if write_counterexamples():
        tracked.mkdir(parents=True, exist_ok=True)
        return tracked / f"{name}.json"
    try:
        rel = tracked.relative_to(TRACKED_RESULTS)
    except ValueError:
        rel = tracked.relative_to(PACKAGE)
    p = _run_dir() / rel / f"{name}.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def rel_path(p: str | Path) -> str:
    """``p`` relative to the repository root when inside it, else absolute."""
    try:
        return str(Path(p).resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(Path(p).resolve())


def tracked_twin(written: str | Path) -> Path | None:
    """The tracked file that ``written`` (a file in a run's directory) stands for:
    ``<run dir>/counterexamples/x`` -> ``proofs_check/counterexamples/x``, any other
    ``<run dir>/rel`` -> ``proofs_check/results/rel``; ``None`` outside the run's directory."""
    written = Path(written).resolve()
    try:
        rel = written.relative_to(_run_dir())
    except ValueError:
        return None
    if rel.parts and rel.parts[0] == TRACKED_COUNTEREXAMPLES.name:
        return PACKAGE / rel
    return TRACKED_RESULTS / rel


def evidence_name(written: str | Path, tracked: str | Path | None = None) -> str:
    """How a verdict row names the file ``written`` (module docstring): its tracked twin
    when there is one and it exists, else ``written`` itself. ``tracked``: the twin's name
    (relative to the repository) when the writer recorded it, as a rate result does in its
    ``evidence``; a result cached in this process then names the same file whatever the
    results directory is when the row is built."""
    twin = REPO_ROOT / tracked if tracked is not None else tracked_twin(written)
    return rel_path(twin if twin is not None and twin.exists() else written)


#: How a verdict row puts the committed file beside the written one (:func:`evidence_row`).
COMMITTED = " (committed: "


def _current_place(tracked: Path) -> Path | None:
    """Where this run writes the file whose tracked twin is ``tracked`` now (``None``:
    ``tracked`` is not a tracked results or counterexample file)."""
    tracked = tracked.resolve()
    if tracked.is_relative_to(TRACKED_COUNTEREXAMPLES.resolve()):
        if write_counterexamples():
            return tracked
        return _run_dir() / tracked.relative_to(PACKAGE)
    if tracked.is_relative_to(TRACKED_RESULTS.resolve()):
        rel = tracked.relative_to(TRACKED_RESULTS.resolve())
        if rel.parts and rel.parts[0] == "rates" and "counterexamples" in rel.parts[:2]:
            return tracked if write_counterexamples() else _run_dir() / rel
        return results_dir() / rel
    return None


def evidence_row(written: str | Path, recorded: str) -> str:
    """How a verdict row names evidence this run wrote (module docstring): ``recorded`` is
    the measurement's name for it (:func:`evidence_name`: the tracked twin when it exists,
    else the written path, returned as it is). With a tracked twin, the row names the file
    in this run's results directory, ``<written> (committed: <tracked>)``, copying
    ``written`` there first when a cached measurement wrote it in another directory; the
    tracked name alone when that is where this run writes."""
    tracked = REPO_ROOT / recorded
    here = _current_place(tracked) if tracked.exists() else None
    if here is None or here.resolve() == tracked.resolve():
        return recorded
    src = Path(written).resolve()
    if src != here.resolve() and src.exists():
        atomic_write_bytes(here, src.read_bytes())
    return f"{rel_path(here)}{COMMITTED}{recorded})"


def evidence_paths(evidence: str) -> tuple[str, str | None]:
    """``(written, committed)`` of a row's ``evidence`` (:func:`evidence_row`); ``committed``
    is ``None`` when the row names one file (or describes a search)."""
    if evidence.endswith(")") and COMMITTED in evidence:
        written, committed = evidence[:-1].rsplit(COMMITTED, 1)
        return written, committed
    return evidence, None


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a
    rename, so a concurrent reader sees the old or the new file, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))

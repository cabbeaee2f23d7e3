"""Installing lexisafe-check without the ``dev`` extra gives a working ledger command.

* Every third-party module that ``proofs_check``, ``lexi_tabular`` and ``lexi_deep`` import
  at run time (their non-test modules, walked with ``ast``, lazy imports inside functions
  included) belongs to a distribution declared in ``[project].dependencies`` of
  ``pyproject.toml``, not only in an extra (``importlib.metadata.packages_distributions``
  maps module names to distributions).
* The installed console script ``lexisafe verdicts --claim lemma1.eq20 --json`` prints the
  ledger row as JSON on stdout (progress on stderr), from outside the repository.
* The data files it reads at run time (stored counterexamples, committed rate evidence) are
  package data, so a non-editable install has them.
* ``-m slow``: a fresh plain venv (no system site-packages), ``pip install torch==2.13.0 .``
  (the CPU torch first, as ``.ci/run`` does; no extras), then the same command in it.
"""

from __future__ import annotations

import ast
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("proofs_check", "lexi_tabular", "lexi_deep")
CLAIM = "lemma1.eq20"


# ----------------------------------------------------------------------------- helpers
def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_name(req: str) -> str:
    return _canon(re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req).group(1))


def declared(pyproject: Path = ROOT / "pyproject.toml") -> tuple[set[str], dict[str, set[str]]]:
    """The runtime requirements and each extra's, as canonical distribution names."""
    project = tomllib.loads(pyproject.read_text())["project"]
    runtime = {_requirement_name(r) for r in project.get("dependencies", [])}
    extras = {
        k: {_requirement_name(r) for r in v}
        for k, v in project.get("optional-dependencies", {}).items()
    }
    return runtime, extras


def _guarded(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    """Whether an import sits under ``if TYPE_CHECKING:`` or in a ``try`` whose handler
    catches ``ImportError`` (an optional dependency, not needed at run time)."""
    child, p = node, parents.get(node)
    while p is not None:
        if isinstance(p, ast.If) and "TYPE_CHECKING" in ast.unparse(p.test) and child in p.body:
            return True
        if isinstance(p, ast.Try) and child in p.body:
            for h in p.handlers:
                names = ast.unparse(h.type) if h.type is not None else "BaseException"
                if "ImportError" in names or "ModuleNotFoundError" in names:
                    return True
        child, p = p, parents.get(p)
    return False


def imported_modules(source: str) -> set[str]:
    """Top-level names of the absolute imports of ``source`` needed at run time."""
    tree = ast.parse(source)
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        if not _guarded(node, parents):
            out |= {n.split(".")[0] for n in names}
    return out


def runtime_modules(package: str) -> dict[str, list[str]]:
    """Third-party top-level modules imported by ``package``'s non-test modules, with the
    files importing each."""
    own = set(PACKAGES)
    found: dict[str, list[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT)
        if path.name.startswith("test_") or path.name == "conftest.py" or "tests" in rel.parts:
            continue
        for mod in imported_modules(path.read_text()):
            if mod in sys.stdlib_module_names or mod in own or mod == "__future__":
                continue
            found.setdefault(mod, []).append(str(rel))
    return found


def undeclared(modules: dict[str, list[str]], runtime: set[str]) -> dict[str, str]:
    """The modules whose distribution is not a runtime requirement (and why)."""
    dists = importlib.metadata.packages_distributions()
    bad = {}
    for mod, files in sorted(modules.items()):
        names = {_canon(d) for d in dists.get(mod, [])}
        if not names:
            bad[mod] = f"not installed (imported by {files[0]})"
        elif not names & runtime:
            bad[mod] = f"distribution {sorted(names)} is not a runtime dependency ({files[0]})"
    return bad


# ----------------------------------------------------------------------------- the checks
def test_every_runtime_import_is_a_declared_dependency():
    runtime, extras = declared()
    modules: dict[str, list[str]] = {}
    for pkg in PACKAGES:
        for mod, files in runtime_modules(pkg).items():
            modules.setdefault(mod, []).extend(files)
    assert {"numpy", "scipy", "torch", "hypothesis"} <= set(modules)  # the walk sees imports
    assert undeclared(modules, runtime) == {}
    # the dev extra is for development only: nothing at run time imports it
    dev_only = extras.get("dev", set()) - runtime
    assert dev_only, "expected a dev extra (pytest, ruff)"


def test_negative_control_a_dev_only_import_is_caught():
    src = (
        "import numpy as np\nfrom scipy import stats\nfrom . import sibling\n"
        "def f():\n    import pytest\n"
        "try:\n    import not_a_real_module\nexcept ImportError:\n    pass\n"
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import ruff\n"
    )
    mods = imported_modules(src)
    assert mods == {"numpy", "scipy", "pytest", "typing"}
    runtime, _ = declared()
    bad = undeclared({m: ["x.py"] for m in mods - {"typing"}}, runtime)
    assert set(bad) == {"pytest"}


def package_data_misses(pyproject: Path = ROOT / "pyproject.toml") -> list[str]:
    """The data files ``proofs_check`` reads at run time (the stored counterexamples, the
    committed rate evidence) that ``[tool.setuptools.package-data]`` does not ship: a
    non-editable install would run without them (the stored counterexamples are what every
    run re-checks and what the rows cite)."""
    from fnmatch import fnmatch

    cfg = tomllib.loads(pyproject.read_text()).get("tool", {}).get("setuptools", {})
    patterns = cfg.get("package-data", {}).get("proofs_check", [])
    pkg = ROOT / "proofs_check"
    needed = sorted(pkg.glob("counterexamples/*.json")) + sorted(pkg.glob("results/rates/*/*.json"))
    return [
        str(f.relative_to(pkg))
        for f in needed
        if not any(fnmatch(str(f.relative_to(pkg)), pat) for pat in patterns)
    ]


def test_run_time_data_files_are_package_data(tmp_path):
    missing = package_data_misses()
    assert not missing, (
        f"{len(missing)} data files are not package data, e.g. {missing[:3]}: add to "
        'pyproject.toml [tool.setuptools.package-data] proofs_check = ["counterexamples/*.json", '
        '"results/rates/*/*.json", "results/rates/*/*.png"]'
    )
    # negative control: a pyproject without the stanza misses every stored counterexample
    bare = tmp_path / "pyproject.toml"
    bare.write_text('[project]\nname = "x"\n')
    assert "counterexamples/lemma1.eq20.json" in package_data_misses(bare)


def _lexisafe_script() -> str:
    here = Path(sys.executable).parent / "lexisafe"
    found = str(here) if here.exists() else shutil.which("lexisafe")
    if not found:
        pytest.fail("the lexisafe console script is not installed (pip install -e .)")
    return found


def _check_row(stdout: str) -> dict:
    rows = json.loads(stdout)  # stdout is the JSON alone
    assert [r["id"] for r in rows] == [CLAIM]
    (row,) = rows
    assert {"id", "verdict", "expected", "figure", "evidence"} <= set(row)
    assert row["verdict"] == row["expected"] == "refuted"
    return row


def _run(cmd: list[str], tmp: Path, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, LEXISAFE_RESULTS=str(tmp / "results"), **kw.pop("env", {}))
    env.pop("LEXISAFE_WRITE_RESULTS", None)
    return subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, **kw)


def test_installed_console_script_prints_the_ledger_row(tmp_path):
    p = _run([_lexisafe_script(), "verdicts", "--claim", CLAIM, "--json"], tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    row = _check_row(p.stdout)
    # the file this run wrote (under LEXISAFE_RESULTS), with the committed one beside it
    written = tmp_path / "results" / "counterexamples" / f"{CLAIM}.json"
    assert row["evidence"] == f"{written} (committed: proofs_check/counterexamples/{CLAIM}.json)"
    assert written.exists()
    assert "claims" in p.stderr  # the progress bar went to stderr


@pytest.mark.slow
def test_fresh_venv_install_without_extras(tmp_path):
    """A plain venv, ``pip install torch==2.13.0 <repo>`` (no extras), then the command."""
    venv = tmp_path / "venv"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    out = subprocess.run(
        [str(py), "-c", "import sys; print(sys.prefix != sys.base_prefix)"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "True"
    cfg = (venv / "pyvenv.cfg").read_text()
    assert "include-system-site-packages = false" in cfg
    pip = _run(
        [str(py), "-m", "pip", "install", "-q", "torch==2.13.0", str(ROOT)], tmp_path, timeout=3000
    )
    assert pip.returncode == 0, pip.stdout[-2000:] + pip.stderr[-3000:]
    installed = time.perf_counter() - t0
    # no dev extra: pytest is not there
    probe = _run([str(py), "-c", "import pytest"], tmp_path, timeout=60)
    assert probe.returncode != 0
    p = _run(
        [str(venv / "bin" / "lexisafe"), "verdicts", "--claim", CLAIM, "--json"],
        tmp_path,
        timeout=900,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    row = _check_row(p.stdout)
    # the stored counterexample ships with the package (package data) and is what is cited
    assert row["evidence"] == f"proofs_check/counterexamples/{CLAIM}.json", row["evidence"]
    print(f"fresh venv: install {installed:.0f} s, total {time.perf_counter() - t0:.0f} s")

"""``python -m proofs_check COMMAND``: the same commands as ``lexisafe`` (``proofs_check.cli``),
e.g. ``python -m proofs_check verdicts --json`` or ``python -m proofs_check counterexamples
--write`` (re-runs the searches and rewrites every stored counterexample)."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())

"""``python -m proofs_check verdicts [--json]``: the ledger with current verdicts.

``python -m proofs_check counterexamples --write`` re-runs the searches and rewrites every
stored counterexample (``LEXISAFE_WRITE_COUNTEREXAMPLES=1``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (1 if a verdict differs from the ledger)."""
    ap = argparse.ArgumentParser(prog="python -m proofs_check")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("verdicts", help="measure every claim")
    v.add_argument("--json", action="store_true", help="print a JSON list")
    c = sub.add_parser("counterexamples", help="re-run the searches")
    c.add_argument("--write", action="store_true", help="overwrite stored counterexamples")
    args = ap.parse_args(argv)
    if args.cmd == "counterexamples" and args.write:
        os.environ["LEXISAFE_WRITE_COUNTEREXAMPLES"] = "1"
    from .checks.registry import verdicts

    rows = verdicts()
    if args.cmd == "verdicts" and args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            mark = "" if r["verdict"] == r["expected"] else f"  (expected {r['expected']})"
            print(f"{r['id']:34s} {r['verdict']:12s}{mark}  {r['figure']}")
    return 0 if all(r["verdict"] == r["expected"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

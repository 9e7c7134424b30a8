"""``python -m smplicit.fit_scan SCAN [--labels LABELS] --out DIR``: the scan-fitting CLI.

Kept as the documented entry point; the CLI lives in ``smplicit.scan.cli`` (also
``python -m smplicit.scan``). See ``docs/scan_fitting.md``.
"""

from smplicit.scan.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())

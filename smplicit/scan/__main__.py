"""``python -m smplicit.scan SCAN [--labels LABELS] --out DIR``: see ``smplicit.scan.cli``."""

from smplicit.scan.cli import main

if __name__ == "__main__":
    raise SystemExit(main())

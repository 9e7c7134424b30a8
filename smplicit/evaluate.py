"""``python -m smplicit.evaluate``: evaluate trained garment clusters on held-out garments.

    python -m smplicit.evaluate --cluster upper [--weights smplicit/weights/upper.pt] [--n 8]
        [--seed 1000] [--out runs/eval_upper] [--resolutions 128,256] [--samples 40]
        [--fixed-samples]
    python -m smplicit.evaluate --cluster all --out runs/eval_all
    python -m smplicit.evaluate --prototypes-png docs/img/prototypes_learned.png

Kept as the documented entry point; what is measured and where each part lives is in
``smplicit.evaluation``, the CLI in ``smplicit.evaluation.cli``.
"""

from smplicit.evaluation.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())

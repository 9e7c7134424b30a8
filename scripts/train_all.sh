#!/usr/bin/env bash
# Train and export the shipped weights of every garment cluster, one after the other.
# Usage: bash scripts/train_all.sh [STEPS]   (writes runs/<cluster>/ and smplicit/weights/)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-700}
for c in upper pants skirt hair shoes; do
  python -m smplicit.train --cluster "$c" --out "runs/$c" --steps "$STEPS" \
    --export "smplicit/weights/$c.pt"
done

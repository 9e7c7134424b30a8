#!/usr/bin/env bash
# Train and export the shipped weights of every garment cluster, one after the other, with
# the recipe each shipped file was trained with (its train_config says the same).
# Usage: bash scripts/train_all.sh   (writes runs/<cluster>/ and smplicit/weights/)
# Times on 2 CPU cores: docs/garment_models.md.
set -euo pipefail
cd "$(dirname "$0")/.."
train() {  # cluster steps garments body-fraction probe-fraction opening-fraction
  python -m smplicit.cli.train --cluster "$1" --out "runs/$1" --steps "$2" --n-garments "$3" \
    --body-fraction "$4" --probe-fraction "$5" --opening-fraction "$6" \
    --export "smplicit/weights/$1.pt"
}
train upper 4000 960 0.15 0.15 0.25
train pants 1000 320 0.25 0    0
train skirt 4000 640 0.15 0.15 0
train hair  2000 640 0.15 0.15 0
train shoes 2500 480 0.25 0    0

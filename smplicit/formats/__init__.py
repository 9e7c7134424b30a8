"""Input file formats as real tools write them: body estimates (native JSON, FrankMocap
pickles) and cloth-segmentation label maps (schemes, images, per-garment masks)."""

"""Training the garment models: one cluster's decoder, cut encoder and latents on procedural
(or user) garments, and a cluster's start regressor.

``data`` (procedural garments on random bodies and their unsigned-distance samples),
``cluster`` (the auto-decoder training, code fitting against surfaces, prototypes, exported
weights), ``starts`` (examples and training of the start regressor). The commands are
``smplicit.cli.train`` and ``smplicit.cli.train_start``.
"""

"""Evaluating a trained garment cluster on garments it never saw.

Held-out garments are procedural garments with seeds >= 1000 on fresh random bodies
(training uses ``make_training_set(..., seed=0)``, one stream from ``default_rng(0)``).
What is measured, per cluster:

(a) reconstruction: z alone is optimised (``training.cluster.fit_codes``, z_cut from the cut
    encoder, z_style from the latent mean) against the garment's UDF samples and, as in scan
    fitting, the true distance asked where the fit puts surface (``training.cluster.SurfaceQuery``;
    CLI ``--fixed-samples`` turns that off); the fit is meshed with
    ``SMPLicit.mesh_canonical`` and compared with the true mesh (``metrics.chamfer_mm``):
    mean bidirectional surface distance and both one-sided means, in mm;
(b) validity of random garments: z drawn by ``SMPLicit.sample`` must mesh to a non-empty
    surface whose largest connected component holds >= 90 % of the faces, measured on the
    raw marching-cubes mesh and on the mesh ``mesh_canonical`` delivers (small components
    and the second sheet of a closed shell dropped);
(c) latent directions: the mean code moved along each of the first z_cut PCA directions by
    -2..2 std; at each step the covered fraction of the body's arm and leg vertices
    (within ``cover_radius`` of the garment mesh, canonical pose) and the garment's lowest
    point (min y); whether the cluster's main measure is monotone along the first direction;
(d) timing of every part.

Modules: ``config`` (``EvalConfig``, pass marks), ``held_out`` (the garments, the trainable
form of loaded weights), ``mesh_checks`` (coverage, components, raw and delivered meshes),
``reconstruction`` (a), ``validity`` (b), ``directions`` (c), ``cluster`` (all of them for one
cluster, with (d)), ``table`` (the printed table), ``json_io`` (``eval.json``),
``prototypes`` (the prototype picture), ``metrics`` (IoU and surface distances, shared by
every evaluation). The command is ``smplicit.cli.evaluate``. Pipeline runs on synthetic
scenes are scored by ``scenes`` (command ``smplicit.cli.evaluate_scenes``).
"""

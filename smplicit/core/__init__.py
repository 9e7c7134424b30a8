"""The SMPLicit model itself: the garment decoder, its folded fast evaluation, the clusters, the
meshing of an unsigned distance field, the model that ties one decoder per cluster to a
body model, and a posed person dressed in its garments.

``network`` (the official decoder architecture and state-dict names), ``udf_eval`` (the
P_beta encoding folded into the first layer), ``clusters`` (the five clusters: canonical
pose, encoding vertices, box, sizes), ``meshing`` (narrow-band octree meshing of a UDF),
``model`` (``SMPLicit``: weights, latents, prototypes, meshing a code on a body),
``dressing`` (a posed person dressed: each code meshed, the layers resolved, posed),
``cut_encoder`` (occlusion image U to z_cut), ``start_regressor`` (a garment's code read off
its mask, for the fit's starts), ``official`` (the official checkpoints, for users who have
them), ``precision`` (bfloat16 only where this CPU runs it faster).
"""

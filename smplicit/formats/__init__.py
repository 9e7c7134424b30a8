"""File formats: inputs as real tools write them, and what the project writes.

Inputs: body estimates (``body_estimates``, native JSON; ``frankmocap`` pickles, read by the
restricted unpickler of ``safe_pickle``) and cloth-segmentation label maps
(``label_schemes``, ``label_images``, ``label_maps``, ``garment_masks``). Outputs: artifact
kinds and atomic writes (``fileio``), one image's people as layered meshes and their npz
form (``layered``).
"""

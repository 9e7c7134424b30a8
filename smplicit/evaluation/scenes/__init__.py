"""Scoring a pipeline run on synthetic scenes against their ground truth.

``python -m smplicit.cli.evaluate_scenes --data DIR --run OUT`` (usage in
``smplicit.evaluation.scenes``). ``DIR`` is a native-layout folder written by
``smplicit.synth.scenes`` (its ``gt/NAME/index.json`` rebuilds every true posed garment
exactly), ``OUT`` the pipeline's output for it (or for the same scenes in another layout,
e.g. ``smplicit.synth.original_layout``).
Reported, per garment group and overall:

- silhouette IoU of the re-rendered garments against the input segmentation (the
  ``render_check`` figures of ``OUT/summary.json``);
- 3D: bidirectional mean surface distance (mm, ``metrics.chamfer_mm``) between each fitted
  posed garment (``OUT/<image>/mesh_layers/layered_meshes.npz``) and the true one it is
  matched to. Matching is by *layer group* (``GROUP_OF``: upper and coat are one group, since
  a jacket worn alone is the true slot ``upper`` but is parsed and fitted as ``coat``; pants;
  skirt; hair; shoes): within a person and group, true and fitted garments are paired to the
  smallest total distance. A true garment left without a fitted one is *missing*: listed,
  and entered in ``mean_chamfer_mm_with_missing`` at ``missing_mm`` (``MISSING_PENALTY_MM``);
  ``mean_chamfer_mm`` is over the matched garments only, and ``coverage`` is the matched
  share. A fitted garment left without a true one is listed as *extra*;
- the fitted people are compared where they are (``align="none"``: native body estimates
  share the true camera, so the frames agree), or after moving each person, body and
  garments together, onto its true body: by the mean offset of the body vertices
  (``"translation"``) or by the similarity (scale, rotation, translation) that best maps the
  fitted body's vertices onto the true ones (``"similarity"``, Umeyama; for runs whose bodies
  are not metric truth, e.g. FrankMocap input). A run posed in a camera of its own (the
  assumed camera of FrankMocap input) is first carried into the true camera's world frame,
  keeping camera coordinates (``camera_change``). Each person's alignment is reported
  (``alignment``: scale, rotation in degrees, how far it moves the body's centroid in mm,
  and how much of that is along the true camera's axis, ``depth_mm``, and across it);
- bodies: mean 3D vertex error (mm, after the alignment) and mean 2D error (pixels) of the
  body vertices, estimate and refined (``OUT/<image>/body_refinement/bodies.json``), each
  projected with the run's camera, against the true bodies projected with the true camera;
  overall and for the head, hands and feet.

Modules: ``groups`` (layer groups, the missing penalty), ``alignment`` (similarities and how a
fitted person is put onto its truth), ``truth`` (the true scene, the run's meshes and camera),
``matching`` (pairing garments, one image scored), ``summary`` (the 3D figures over images),
``bodies`` (2D body vertex errors), ``run`` (one run's figures). The command is
``smplicit.cli.evaluate_scenes``.
"""

from smplicit.evaluation.scenes.alignment import (
    ALIGNMENTS,
    Similarity,
    align_person,
    camera_change,
    icp_similarity,
    transform_layers,
    translation_onto,
    umeyama,
)
from smplicit.evaluation.scenes.bodies import body_errors
from smplicit.evaluation.scenes.groups import GROUP_OF, GROUPS, MISSING_PENALTY_MM
from smplicit.evaluation.scenes.matching import (
    GarmentMatch,
    ItemEvaluation,
    evaluate_item,
    match_person,
    place_fitted,
)
from smplicit.evaluation.scenes.run import evaluate_run, items_of
from smplicit.evaluation.scenes.summary import summarise_garments
from smplicit.evaluation.scenes.truth import (
    ItemTruth,
    TrueGarment,
    TruePerson,
    load_fitted,
    load_truth,
    run_camera,
    truth_from_index,
)

__all__ = ["ALIGNMENTS", "GROUPS", "GROUP_OF", "MISSING_PENALTY_MM", "GarmentMatch",
           "ItemEvaluation", "ItemTruth", "Similarity", "TrueGarment", "TruePerson",
           "align_person", "body_errors", "camera_change", "evaluate_item", "evaluate_run",
           "icp_similarity", "items_of", "load_fitted", "load_truth", "match_person",
           "place_fitted", "run_camera", "summarise_garments", "transform_layers",
           "translation_onto", "truth_from_index", "umeyama"]

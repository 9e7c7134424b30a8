"""Score a pipeline run on synthetic scenes against their ground truth.

    python -m smplicit.evaluate_scenes --data DIR --run OUT [--samples 20000]
        [--align none|translation|similarity] [--missing-mm 100] [--json F]

Kept as the documented entry point and the public names the benchmark imports; what is
scored and where each part lives is in ``smplicit.evaluation.scenes``.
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
from smplicit.evaluation.scenes.cli import main
from smplicit.evaluation.scenes.groups import GROUP_OF, GROUPS, MISSING_PENALTY_MM
from smplicit.evaluation.scenes.matching import (
    GarmentMatch,
    ItemEvaluation,
    evaluate_item,
    match_person,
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
)

__all__ = ["ALIGNMENTS", "GROUPS", "GROUP_OF", "MISSING_PENALTY_MM", "GarmentMatch",
           "ItemEvaluation", "ItemTruth", "Similarity", "TrueGarment", "TruePerson",
           "align_person", "body_errors", "camera_change", "evaluate_item", "evaluate_run",
           "icp_similarity", "items_of", "load_fitted", "load_truth", "main", "match_person",
           "run_camera", "summarise_garments", "transform_layers", "translation_onto",
           "umeyama"]

if __name__ == "__main__":
    raise SystemExit(main())

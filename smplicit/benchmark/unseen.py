"""The truth beside one run's fit, through the image's camera and a turned one: the pipeline's
debug view of what the input camera cannot see (``render_check``'s ``unseen_view``), counted
as the held-out benchmark counts its views."""

from __future__ import annotations

import functools
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["UNSEEN_VIEW_FORMAT", "unseen_view"]

UNSEEN_VIEW_FORMAT = "smplicit-unseen-view/1"


@functools.cache
def _truth_body():
    from smplicit.body import build_body_model

    return build_body_model()


def unseen_view(index: dict, layered: dict, bodies: dict[str, Any], angle_deg: float,
                body=None) -> tuple[np.ndarray, dict[str, Any]]:
    """The ``unseen_view`` picture and ``unseen_view_scores`` of one image: its truth
    (``index``, a scene's ``gt/NAME/index.json``) and its fit (``layered``, posed with the
    camera of ``bodies``), through the image's camera and turned by ``angle_deg``. ``body``:
    the model the truth was made with (default: the default body model)."""
    from smplicit.benchmark.pictures import scored_views_picture
    from smplicit.benchmark.views import truth_views, view_means
    from smplicit.evaluation.scenes import truth_from_index
    from smplicit.geometry.camera import image_camera

    item = Path(str(index.get("image", ""))).stem
    truth = truth_from_index(index, item, body if body is not None else _truth_body())
    views, codes = truth_views(truth, layered, image_camera(bodies), (float(angle_deg),))
    scores = {"format": UNSEEN_VIEW_FORMAT, "angle_deg": float(angle_deg),
              "views": view_means(views),
              "pairs": {k: [asdict(r) for r in rows] for k, rows in views.items()}}
    return scored_views_picture(codes), scores

"""The library's commands, one module each, run as ``python -m smplicit.cli.NAME``.

``train`` and ``train_start`` (the garment models), ``evaluate`` (held-out garments),
``generate`` (a body in prototype garments, as a GLB), ``edit`` (a reconstruction edited
without refitting), ``fit_scan`` (body and garments fitted to a 3D scan), ``evaluate_scenes``
(a pipeline run scored against synthetic truth), ``benchmark`` (the held-out benchmark),
``body_demo`` (the body model posed and rendered). The pipeline's own command is
``run_pipeline.py`` (``pipeline.cli``).
"""

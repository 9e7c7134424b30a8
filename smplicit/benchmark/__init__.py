"""A held-out benchmark that cannot be tuned to.

    python -m smplicit.cli.benchmark --suite smoke|standard|full --out DIR [--compare OLD.json]
        [--keep-going] [--threads N]

Scenes come from reserved seeds (``suites.RESERVED_SEED_START`` and up; development and
tuning use seeds below ``suites.DEVELOPMENT_SEED_END``), one block per suite and condition;
they are used by this command only, never to choose a parameter. Per condition (exact
bodies, noisy estimates, FrankMocap-format bodies, corrupted parses, crowds) the scenes are
generated (``data``), the pipeline runs on them in a child process (``run``), and the run is
scored (``score``: ``smplicit.evaluation.scenes`` for the 3D figures and bodies, ``views`` for
silhouettes against the true garments in the input view and in held-out views). Writes
``DIR/results.json`` and ``DIR/results.md`` (``report``). See docs/benchmark.md.

Modules: ``suites`` (suites, conditions, seeds), ``data``, ``run``, ``views``, ``score``,
``report``, ``cli``.
"""

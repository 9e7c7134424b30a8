"""The benchmark's suites, conditions and reserved seeds.

Seeds below ``DEVELOPMENT_SEED_END`` are for development and tuning; seeds from
``RESERVED_SEED_START`` up are used by ``python -m smplicit.cli.benchmark`` only, and never to
choose a parameter. Each (suite, condition) owns a block of ``SEED_BLOCK`` reserved seeds;
its scenes are the first seeds of the block that generate (a seed whose scene cannot be
built is listed with the reason and the next one is taken), so the scenes are fixed by the
suite and condition alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from smplicit.synth.scenes import SceneConfig

__all__ = ["CONDITIONS", "DEVELOPMENT_SEED_END", "RESERVED_SEED_START", "SEED_BLOCK", "SUITES",
           "Bars", "ConditionSpec", "Suite", "seed_block"]

DEVELOPMENT_SEED_END = 1_000
RESERVED_SEED_START = 10_000
SEED_BLOCK = 100
"""Reserved seeds per (suite, condition): room for the images and the seeds that fail."""
CONDITIONS: tuple[str, ...] = ("exact", "noisy", "frankmocap", "corrupted", "crowd", "asreal")
_FIRST_CONDITIONS = 5
"""The conditions the seed blocks were first laid out for (``seed_block``): the later ones
take blocks after all of theirs, so that adding a condition never changes another's scenes."""
_SUITE_SLOTS = 3

# Rendered images are only looked at (the pipeline reads labels, instances and bodies), so
# the RGB render uses few samples.
_SCENE = SceneConfig(max_people=3, spp=8)
_EXACT = replace(_SCENE, pose_noise_deg=0.0, shape_noise=0.0, transl_noise=0.0)
# SceneConfig has no spacing option: a crowd is many people in the scenes' usual row, where
# neighbours overlap in the image.
_CROWD = replace(_SCENE, min_people=5, max_people=6)
# As users bring them: FrankMocap files with repeated entries, corrupted parses, spectators
# with no labels, instance maps binary, merged or missing, JPEG, some photos small; in each
# image one person in shorts running, jumping or kneeling.
_AS_REAL = replace(_SCENE, spectators=3, action_shorts=True)

FAST_OVERRIDES: tuple[str, ...] = (
    "fit_garments.fit.iterations=6", "fit_garments.fit.positive_rays=60",
    "fit_garments.fit.negative_rays=40", "fit_garments.fit.samples_per_ray=6",
    "fit_garments.fit.init_from_prototypes=false", "mesh_layers.resolution=64",
    "fit_garments.fit.mesh_resolution=64", "render_check.rgb_spp=1",
)  # fmt: skip
"""The smoke suite's pipeline overrides: few rays and iterations, coarse meshes (as the
tests' FAST)."""


@dataclass(frozen=True)
class ConditionSpec:
    """How one condition's scenes are made and scored."""

    name: str
    """One of ``CONDITIONS``."""
    images: int
    """Scenes generated."""
    scene: SceneConfig
    layout: str = "native"
    """``native`` (body estimates) or ``frankmocap`` (``smplicit.synth.original_layout``)."""
    corrupt: bool = False
    """Corrupt the parses (``smplicit.synth.corrupt``); the truth stays the clean scene."""
    alignment: str = "none"
    """How fitted people are put onto the true ones before 3D and held-out scores
    (``smplicit.evaluation.scenes.ALIGNMENTS``): ``similarity`` where bodies are not metric."""
    repeats: bool = False
    """``frankmocap`` layout: every detection listed twice, as FrankMocap's body demo does."""
    jpeg_quality: int = 0
    """> 0: the images the pipeline reads are JPEG of this quality."""
    instance_variants: bool = False
    """Image k's instance map, by k mod 4: as drawn, binary (0/255), two neighbours merged
    into one id, or none at all."""
    small_every: int = 0
    """> 0: every this-many-th scene is drawn at a third of the size (a small photo)."""
    time_native: bool = False
    """Also run the same scenes in the native layout (unscored) and report the time per
    person against it: what the inputs' layout costs."""


@dataclass(frozen=True)
class Bars:
    """Loose bars a suite must pass (the smoke suite: they catch breakage, not regressions)."""

    min_iou_parse: float = 0.3
    """Mean input-view IoU against the parse (render_check)."""
    min_iou_input_truth: float = 0.3
    """Mean input-view IoU against the true garments."""
    min_coverage: float = 0.5
    """Share of the true garments that were fitted."""
    max_chamfer_mm: float = 60.0
    """Mean 3D distance of the fitted garments."""


@dataclass(frozen=True)
class Suite:
    name: str
    index: int
    """Which block of reserved seeds the suite's conditions use."""
    conditions: tuple[ConditionSpec, ...]
    overrides: tuple[str, ...] = ()
    """Pipeline overrides (``STAGE.KEY=VALUE``); empty: default parameters."""
    heldout_angles: tuple[float, ...] = (90.0,)
    """Held-out cameras: the image camera turned this much about the vertical, degrees."""
    samples: int = 20000
    """Surface samples per mesh for the 3D distances."""
    bars: Bars | None = None
    minutes: float = field(default=0.0, compare=False)
    """The time the suite is meant to take on 2 cores, minutes."""

    def condition(self, name: str) -> ConditionSpec:
        for c in self.conditions:
            if c.name == name:
                return c
        raise ValueError(f"suite {self.name!r} has no condition {name!r}; it has "
                         f"{[c.name for c in self.conditions]}")


def seed_block(suite: Suite, condition: str) -> range:
    """The reserved seeds of one (suite, condition)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; conditions: {list(CONDITIONS)}")
    k = CONDITIONS.index(condition)
    if k < _FIRST_CONDITIONS:
        block = _FIRST_CONDITIONS * suite.index + k
    else:
        later = len(CONDITIONS) - _FIRST_CONDITIONS
        block = (_FIRST_CONDITIONS * _SUITE_SLOTS + later * suite.index
                 + k - _FIRST_CONDITIONS)
    start = RESERVED_SEED_START + SEED_BLOCK * block
    return range(start, start + SEED_BLOCK)


def _conditions(images: dict[str, int], max_people: int) -> tuple[ConditionSpec, ...]:
    """Every condition, ``images[name]`` scenes each, up to ``max_people`` (crowds: more)."""
    scene = replace(_SCENE, max_people=max_people)
    exact = replace(_EXACT, max_people=max_people)
    return (ConditionSpec("exact", images["exact"], exact),
            ConditionSpec("noisy", images["noisy"], scene),
            ConditionSpec("frankmocap", images["frankmocap"], scene, layout="frankmocap",
                          alignment="similarity"),
            ConditionSpec("corrupted", images["corrupted"], scene, corrupt=True),
            ConditionSpec("crowd", images["crowd"], _CROWD),
            ConditionSpec("asreal", images["asreal"], _AS_REAL, layout="frankmocap",
                          corrupt=True, alignment="similarity", repeats=True, jpeg_quality=85,
                          instance_variants=True, small_every=3, time_native=True))


_SMOKE_SCENE = replace(_SCENE, max_people=2, max_garments=3)
SUITES: dict[str, Suite] = {
    "smoke": Suite(
        "smoke", 0,
        (ConditionSpec("exact", 1, replace(_SMOKE_SCENE, pose_noise_deg=0.0, shape_noise=0.0,
                                           transl_noise=0.0)),
         ConditionSpec("corrupted", 1, _SMOKE_SCENE, corrupt=True)),
        overrides=FAST_OVERRIDES, samples=5000, bars=Bars(), minutes=3),
    # Sized from measured pieces (docs/benchmark.md): ~25 s of pipeline per garment on a
    # 2-core CPU without native bfloat16, ~2.75 garments a person.
    "standard": Suite("standard", 1, _conditions(
        {"exact": 3, "noisy": 3, "frankmocap": 2, "corrupted": 2, "crowd": 1, "asreal": 4}, 3),
        heldout_angles=(90.0, 45.0), minutes=45),
    "full": Suite("full", 2, _conditions(
        {"exact": 20, "noisy": 20, "frankmocap": 12, "corrupted": 20, "crowd": 8,
         "asreal": 12}, 4),
        heldout_angles=(90.0, 45.0), minutes=600),
}

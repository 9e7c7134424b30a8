"""The 24-joint SMPL layout that every backend speaks, and how Anny's bones map onto it."""

from __future__ import annotations

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)  # fmt: skip
SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)  # fmt: skip
NUM_JOINTS = 24
JOINT = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}

# Body parts, for per-vertex labels and for choosing the vertices a garment is encoded on.
PART_NAMES: tuple[str, ...] = (
    "torso", "head", "left_arm", "right_arm", "left_hand", "right_hand",
    "left_leg", "right_leg", "left_foot", "right_foot",
)  # fmt: skip
PART = {name: i for i, name in enumerate(PART_NAMES)}
# Each joint's vertices belong to one part (a vertex takes the part of its heaviest joint).
JOINT_TO_PART: tuple[str, ...] = (
    "torso", "left_leg", "right_leg", "torso", "left_leg", "right_leg", "torso",
    "left_foot", "right_foot", "torso", "left_foot", "right_foot", "head",
    "torso", "torso", "head", "left_arm", "right_arm",
    "left_arm", "right_arm", "left_hand", "right_hand", "left_hand", "right_hand",
)  # fmt: skip
# Region aliases accepted wherever a list of parts is.
REGION_ALIASES: dict[str, tuple[str, ...]] = {
    "arms": ("left_arm", "right_arm"),
    "hands": ("left_hand", "right_hand"),
    "legs": ("left_leg", "right_leg"),
    "feet": ("left_foot", "right_foot"),
    "all": PART_NAMES,
}


def resolve_parts(region: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Expand a region (a part name, an alias, or a list of either) into part names."""
    names = (region,) if isinstance(region, str) else tuple(region)
    parts: list[str] = []
    for name in names:
        expanded = REGION_ALIASES.get(name, (name,))
        for part in expanded:
            if part not in PART:
                raise ValueError(
                    f"unknown body part or region {name!r}; expected one of "
                    f"{sorted(PART) + sorted(REGION_ALIASES)}"
                )
            if part not in parts:
                parts.append(part)
    return tuple(parts)


def _side(bones: tuple[str, ...], side: str) -> tuple[str, ...]:
    return tuple(f"{b}.{side}" for b in bones)


_FINGERS = tuple(f"finger{f}-{s}" for f in range(1, 6) for s in range(1, 4))
_METACARPALS = tuple(f"metacarpal{i}" for i in range(1, 5))
_TOES = tuple(f"toe1-{s}" for s in (1, 2)) + tuple(
    f"toe{t}-{s}" for t in range(2, 6) for s in (1, 2, 3)
)

# SMPL joint -> (Anny bones driven rigidly by it, the bone whose head is the joint position).
# Anny has 104 bones; groups of them move together under one SMPL joint, so an estimator that
# speaks SMPL joints can drive Anny. Twist bones (upperarm02, lowerarm02, upperleg02, ...)
# follow their group; fingers and toes move with the hand and foot joints.
ANNY_BONE_GROUPS: dict[str, tuple[tuple[str, ...], str]] = {
    "pelvis": (("root", "pelvis.L", "pelvis.R", "spine05"), "root"),
    "spine1": (("spine04",), "spine04"),
    "spine2": (("spine03",), "spine03"),
    "spine3": (("spine02", "spine01"), "spine02"),
    "neck": (("neck01", "neck02", "neck03"), "neck01"),
    "head": (("head", "eye.L", "eye.R"), "head"),
}
for _s, _name in (("L", "left"), ("R", "right")):
    ANNY_BONE_GROUPS.update({
        f"{_name}_hip": (_side(("upperleg01", "upperleg02"), _s), f"upperleg01.{_s}"),
        f"{_name}_knee": (_side(("lowerleg01", "lowerleg02"), _s), f"lowerleg01.{_s}"),
        f"{_name}_ankle": (_side(("foot",), _s), f"foot.{_s}"),
        f"{_name}_foot": (_side(_TOES, _s), f"toe3-1.{_s}"),
        f"{_name}_collar": (_side(("clavicle", "shoulder01"), _s), f"clavicle.{_s}"),
        f"{_name}_shoulder": (_side(("upperarm01", "upperarm02"), _s), f"upperarm01.{_s}"),
        f"{_name}_elbow": (_side(("lowerarm01", "lowerarm02"), _s), f"lowerarm01.{_s}"),
        f"{_name}_wrist": (_side(("wrist",) + _METACARPALS, _s), f"wrist.{_s}"),
        f"{_name}_hand": (_side(_FINGERS, _s), f"finger3-1.{_s}"),
    })  # fmt: skip

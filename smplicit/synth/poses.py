"""Plausible random body poses in the SMPL layout, within joint limits.

A pose is built from a few interpretable choices (arms down / raised / bent, a walking or
standing stance, a turn of the body), each drawn within joint limits, plus small jitter on
every joint. Angles are radians, axis-angle about the canonical axes (Y up, +Z front, +X the
body's left). From the T-pose, +Z raises the left arm and -Z lowers it (mirrored for the
right); -X swings a leg forward; +X bends a knee.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smplicit.body.joints import JOINT, NUM_JOINTS


@dataclass(frozen=True)
class JointLimit:
    """Per-axis limits (radians) of one joint's local rotation vector."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


# Conservative limits, about what people do without effort. Left side; the right side is the
# mirror image (see _mirror). Joints not listed are held within +-0.15 rad.
JOINT_LIMITS: dict[str, JointLimit] = {
    "left_hip": JointLimit((-1.3, -0.4, -0.1), (0.6, 0.4, 0.6)),
    "left_knee": JointLimit((0.0, -0.05, -0.05), (1.6, 0.05, 0.05)),
    "left_ankle": JointLimit((-0.4, -0.2, -0.2), (0.4, 0.2, 0.2)),
    "left_shoulder": JointLimit((-0.9, -0.9, -1.4), (0.9, 0.7, 0.9)),
    "left_elbow": JointLimit((-0.1, -2.0, -0.1), (0.1, 0.0, 0.1)),
    "left_wrist": JointLimit((-0.5, -0.3, -0.5), (0.5, 0.3, 0.5)),
    "left_collar": JointLimit((-0.15, -0.15, -0.2), (0.15, 0.15, 0.2)),
    "spine1": JointLimit((-0.1, -0.3, -0.15), (0.35, 0.3, 0.15)),
    "spine2": JointLimit((-0.1, -0.2, -0.1), (0.2, 0.2, 0.1)),
    "spine3": JointLimit((-0.1, -0.2, -0.1), (0.2, 0.2, 0.1)),
    "neck": JointLimit((-0.3, -0.5, -0.2), (0.4, 0.5, 0.2)),
    "head": JointLimit((-0.2, -0.3, -0.15), (0.3, 0.3, 0.15)),
}
DEFAULT_LIMIT = JointLimit((-0.15,) * 3, (0.15,) * 3)


def _mirror(limit: JointLimit) -> JointLimit:
    # Mirroring through the YZ plane keeps the x rotation and flips y and z.
    lo, hi = limit.lo, limit.hi
    return JointLimit((lo[0], -hi[1], -hi[2]), (hi[0], -lo[1], -lo[2]))


def limits_array() -> tuple[np.ndarray, np.ndarray]:
    """(24, 3) lower and upper limits for every joint; the root (global) is unlimited (inf)."""
    lo = np.full((NUM_JOINTS, 3), DEFAULT_LIMIT.lo[0])
    hi = np.full((NUM_JOINTS, 3), DEFAULT_LIMIT.hi[0])
    for name, lim in JOINT_LIMITS.items():
        lo[JOINT[name]], hi[JOINT[name]] = lim.lo, lim.hi
        if name.startswith("left_"):
            m = _mirror(lim)
            lo[JOINT["right_" + name[5:]]], hi[JOINT["right_" + name[5:]]] = m.lo, m.hi
    lo[0], hi[0] = -np.inf, np.inf
    return lo, hi


def clamp_to_limits(pose: torch.Tensor) -> torch.Tensor:
    """Clamp a pose (B, 24, 3) into the joint limits, component-wise (root untouched)."""
    lo, hi = limits_array()
    return torch.maximum(torch.minimum(pose, pose.new_tensor(hi)), pose.new_tensor(lo))


ARM_STYLES = ("down", "raised", "bent", "akimbo")
LEG_STYLES = ("stand", "walk", "step")
"""Leg styles drawn at random."""
ACTION_LEG_STYLES = ("run", "jump", "kneel")
"""Leg styles given only by name (``leg_style=``), never drawn: the as-real set poses its
people in shorts in them (``SceneConfig.action_shorts``), where a hem is hardest to place."""


def sample_pose(rng: np.random.Generator, arm_style: str | None = None,
                leg_style: str | None = None, turn: float | None = None) -> torch.Tensor:
    """A random plausible pose (1, 24, 3).

    arm_style: one of ARM_STYLES per arm (random when None); leg_style: one of LEG_STYLES
    or ACTION_LEG_STYLES (random among LEG_STYLES when None); turn: rotation of the whole body
    about the vertical axis, radians (random in +-0.8). A jump is not lifted off the floor
    here: the caller places the body (``SceneConfig.action_shorts`` lifts it 5-20 cm).
    """
    if leg_style is not None and leg_style not in LEG_STYLES + ACTION_LEG_STYLES:
        raise ValueError(f"leg_style must be one of {LEG_STYLES + ACTION_LEG_STYLES}, "
                         f"got {leg_style!r}")
    pose = np.zeros((NUM_JOINTS, 3))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        style = arm_style or ARM_STYLES[rng.integers(len(ARM_STYLES))]
        sh, el = JOINT[f"{side}_shoulder"], JOINT[f"{side}_elbow"]
        if style == "down":  # arm lowered from the T towards the side of the body
            pose[sh] = (rng.uniform(-0.3, 0.3), 0.0, -sign * rng.uniform(1.0, 1.3))
            pose[el] = (0.0, -sign * rng.uniform(0.0, 0.4), 0.0)
        elif style == "raised":
            pose[sh] = (rng.uniform(-0.3, 0.3), 0.0, sign * rng.uniform(0.1, 0.8))
            pose[el] = (0.0, -sign * rng.uniform(0.0, 0.8), 0.0)
        elif style == "bent":  # forearm forward
            pose[sh] = (0.0, -sign * rng.uniform(0.0, 0.5), -sign * rng.uniform(0.8, 1.2))
            pose[el] = (0.0, -sign * rng.uniform(1.0, 1.8), 0.0)
        else:  # akimbo: hand on the hip
            pose[sh] = (0.0, sign * 0.3, -sign * rng.uniform(0.6, 0.9))
            pose[el] = (0.0, -sign * rng.uniform(1.3, 1.8), 0.0)
    style = leg_style or LEG_STYLES[rng.integers(len(LEG_STYLES))]
    if style == "walk":
        swing = rng.uniform(0.2, 0.5)
        front = rng.integers(2)
        pose[JOINT["left_hip"], 0] = -swing if front == 0 else swing * 0.6
        pose[JOINT["right_hip"], 0] = swing * 0.6 if front == 0 else -swing
        pose[JOINT["left_knee" if front else "right_knee"], 0] = rng.uniform(0.2, 0.6)
    elif style == "step":
        pose[JOINT["left_hip"], 2] = rng.uniform(0.0, 0.3)
        pose[JOINT["right_hip"], 2] = -rng.uniform(0.0, 0.3)
    pitch, beyond = _action_legs(pose, style, rng) if style in ACTION_LEG_STYLES else (0.0, {})
    pose[1:] += rng.normal(0.0, 0.04, (NUM_JOINTS - 1, 3))
    yaw = rng.uniform(-0.8, 0.8) if turn is None else turn
    pose[0] = (0.0, yaw, 0.0)
    if pitch:  # the body pitched about its own x axis, then turned
        from scipy.spatial.transform import Rotation

        pose[0] = (Rotation.from_rotvec([0.0, yaw, 0.0])
                   * Rotation.from_rotvec([pitch, 0.0, 0.0])).as_rotvec()
    pose = clamp_to_limits(torch.from_numpy(pose).float()[None])
    for (joint, axis), value in beyond.items():
        pose[0, joint, axis] = value
    return pose


def _action_legs(pose: np.ndarray, style: str, rng: np.random.Generator,
                 ) -> tuple[float, dict[tuple[int, int], float]]:
    """Legs (and for a run, the torso) of a running stride, a tuck jump or a kneel, in place
    in ``pose`` (24, 3); which leg leads is drawn. Returns the whole body's pitch about its x
    axis (radians) and the ``{(joint, axis): angle}`` set after clamping, past the effortless
    limits. A kneel's hips lean back (the torso straightened by the spine) so that the lead
    thigh is level, past the hips' 1.3 rad, and the back thigh upright; its back knee bends
    past the knees' 1.6 rad, toes pointed, so that the knee and the lead foot reach the
    floor (within a few cm) rather than the back foot's toes alone."""
    lead, back = (("left", "right"), ("right", "left"))[rng.integers(2)]
    hip, knee = "{}_hip", "{}_knee"
    if style == "run":  # lead thigh forward, back leg pushed off behind, bent high
        pose[JOINT[hip.format(lead)], 0] = -rng.uniform(0.7, 1.1)
        pose[JOINT[knee.format(lead)], 0] = rng.uniform(0.5, 1.0)
        pose[JOINT[hip.format(back)], 0] = rng.uniform(0.3, 0.55)
        pose[JOINT[knee.format(back)], 0] = rng.uniform(1.1, 1.6)
        pose[JOINT["spine1"], 0] = rng.uniform(0.1, 0.3)  # leaning into the stride
    elif style == "jump":  # both thighs up, knees tucked
        for side in (lead, back):
            pose[JOINT[hip.format(side)], 0] = -rng.uniform(0.6, 1.1)
            pose[JOINT[knee.format(side)], 0] = rng.uniform(0.9, 1.5)
    else:  # kneel: the back knee on the floor, shin behind; the lead foot flat in front
        lean = rng.uniform(0.22, 0.3)
        pose[JOINT[hip.format(back)], 0] = lean  # upright once the hips lean back
        pose[JOINT[hip.format(lead)], 0] = -1.3
        pose[JOINT[knee.format(lead)], 0] = rng.uniform(1.45, 1.6)
        pose[JOINT["spine1"], 0] = lean
        return -float(lean), {(JOINT[knee.format(back)], 0): float(rng.uniform(1.75, 1.85)),
                              (JOINT[f"{back}_ankle"], 0): 0.4}
    return 0.0, {}

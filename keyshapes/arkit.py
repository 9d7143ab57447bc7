"""ARKit's 52 blendshape names as an alias table over ICT-FaceKit names (ICT uses ARKit's names with _L/_R
for Left/Right, splits browInnerUp and cheekPuff per side, and adds cheekRaiser and PupilDilate)."""

from __future__ import annotations

ARKIT_52 = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel",
    "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft",
    "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft",
    "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
# ARKit names whose value is the mean of two ICT shapes
MERGED = {"browInnerUp": ("browInnerUp_L", "browInnerUp_R"), "cheekPuff": ("cheekPuff_L", "cheekPuff_R")}


def ict_name(arkit: str) -> str:
    """The ICT name of an ARKit shape (`eyeBlinkLeft` -> `eyeBlink_L`)."""
    for side, suffix in (("Left", "_L"), ("Right", "_R")):
        if arkit.endswith(side):
            return arkit[: -len(side)] + suffix
    return arkit


def to_arkit(weights: dict) -> dict:
    """All 52 ARKit weights from ICT-named weights (shapes the source lacks, like tongueOut, are 0)."""
    out = {}
    for name in ARKIT_52:
        if name in MERGED:
            a, b = MERGED[name]
            out[name] = 0.5 * (weights.get(a, 0.0) + weights.get(b, 0.0))
        else:
            out[name] = float(weights.get(ict_name(name), 0.0))
    return out

"""YuMi right-arm joint order: URDF kinematic order vs the controller's (RAPID / EGM) order.

The URDF chains the joints 1, 2, 7, 3, 4, 5, 6 (joint 7, the arm-angle joint, sits third),
while the controller orders them ``[rax_1 … rax_6, eax_a]`` with joint 7 as the external axis
``eax_a`` (EGM: ``externalJoints[0]``).  Mixing the two silently moves the wrong joint, so
every driver converts here, explicitly, and only here.  Code above drivers/ always uses the
URDF order in radians; RAPID speaks degrees.
"""

from __future__ import annotations

import numpy as np

URDF_JOINT_NAMES: tuple[str, ...] = (
    "joint_1_r", "joint_2_r", "joint_7_r", "joint_3_r", "joint_4_r", "joint_5_r", "joint_6_r",
)
"""The URDF kinematic order (what ``Arm`` positions use)."""

CONTROLLER_AXIS_NAMES: tuple[str, ...] = (
    "rax_1", "rax_2", "rax_3", "rax_4", "rax_5", "rax_6", "eax_a",
)
"""The controller's order (RAPID ``jointtarget``: robax then extax; EGM: joints then external)."""

CONTROLLER_JOINT_NAMES: tuple[str, ...] = (
    "joint_1_r", "joint_2_r", "joint_3_r", "joint_4_r", "joint_5_r", "joint_6_r", "joint_7_r",
)
"""The URDF joint that each controller axis drives, in controller order."""

AXIS_OF_JOINT: dict[str, str] = dict(
    zip(CONTROLLER_JOINT_NAMES, CONTROLLER_AXIS_NAMES, strict=True)
)
"""URDF joint name → controller axis name (``joint_7_r`` → ``eax_a``)."""

URDF_INDEX_OF_AXIS: tuple[int, ...] = tuple(
    URDF_JOINT_NAMES.index(j) for j in CONTROLLER_JOINT_NAMES
)
"""``controller[i] = urdf[URDF_INDEX_OF_AXIS[i]]`` — (0, 1, 3, 4, 5, 6, 2)."""

AXIS_INDEX_OF_URDF: tuple[int, ...] = tuple(
    CONTROLLER_JOINT_NAMES.index(j) for j in URDF_JOINT_NAMES
)
"""``urdf[j] = controller[AXIS_INDEX_OF_URDF[j]]`` — (0, 1, 6, 2, 3, 4, 5)."""

RAPID_UNUSED_EXTAX = 9e9
"""RAPID's value for an external axis that is not there (eax_b … eax_f)."""


def _seven(q, what: str) -> np.ndarray:
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 7:
        raise ValueError(f"{what} needs 7 joint values on its last axis, got shape {a.shape}")
    return a


def urdf_to_controller(q) -> np.ndarray:
    """URDF order ``[1, 2, 7, 3, 4, 5, 6]`` → controller order ``[rax_1..rax_6, eax_a]``.

    Works on one configuration (7,) or a batch (..., 7); units are left unchanged.
    """
    return _seven(q, "urdf_to_controller")[..., list(URDF_INDEX_OF_AXIS)].copy()


def controller_to_urdf(q) -> np.ndarray:
    """Controller order ``[rax_1..rax_6, eax_a]`` → URDF order ``[1, 2, 7, 3, 4, 5, 6]``."""
    return _seven(q, "controller_to_urdf")[..., list(AXIS_INDEX_OF_URDF)].copy()


def urdf_rad_to_controller_deg(q) -> np.ndarray:
    """URDF-order radians → controller-order degrees (what RAPID and EGM joints carry)."""
    return np.degrees(urdf_to_controller(q))


def controller_deg_to_urdf_rad(q_deg) -> np.ndarray:
    """Controller-order degrees → URDF-order radians."""
    return np.radians(controller_to_urdf(q_deg))


def rapid_jointtarget(q) -> str:
    """A RAPID ``jointtarget`` literal (degrees) for URDF-order radians.

    ``[[rax_1, …, rax_6], [eax_a, 9E+09, …]]``: the unused external axes carry 9E+09.
    """
    deg = urdf_rad_to_controller_deg(q)
    if deg.ndim != 1:
        raise ValueError("rapid_jointtarget takes one configuration")
    robax = ",".join(f"{v:.4f}" for v in deg[:6])
    extax = ",".join([f"{deg[6]:.4f}"] + ["9E+09"] * 5)
    return f"[[{robax}],[{extax}]]"


def parse_rapid_jointtarget(text: str) -> np.ndarray:
    """The inverse of :func:`rapid_jointtarget`: a RAPID ``jointtarget`` → URDF-order radians."""
    nums = text.replace("[", " ").replace("]", " ").replace(",", " ").split()
    if len(nums) != 12:
        raise ValueError(f"a jointtarget has 6 robot and 6 external axes, got {len(nums)} values")
    vals = [float(v) for v in nums]
    return controller_deg_to_urdf_rad(np.array(vals[:6] + vals[6:7]))

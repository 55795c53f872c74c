"""Component ids in the simulator's per-pixel id images (evaluation only).

Plant components use their own ids (1..999); station props and the robot use fixed ranges above.
0 means the ray hit nothing (the open front of the lightbox, beyond the far wall).
"""

NOTHING = 0
PLANT_MAX = 999
LIGHTBOX = 1001
TURNTABLE = 1002
TABLE = 1003
CAMERA_STAND = 1004
TURNTABLE_MARKER_BASE = 1100  # + marker index on the turntable
POT_MARKER = 1200
ARM_LINK_BASE = 1300  # + link index
TOOL = 1400


def is_plant(component_id):
    """True where an id belongs to the plant (pot, soil, stems, leaves) — what a mask keeps."""
    return (component_id >= 1) & (component_id <= PLANT_MAX)

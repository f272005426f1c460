"""The observation and action layout, written once: group sizes, part orders, the flat 3023-value
observation of meta_hand.json's ``observation_layout``, the action size.

Observation groups (what the networks read, ``("obs", name)``)::

    hand    186 = joint+tip positions 66 (17+5 points x 3) | DoF angles 23 | link velocities 51
                  (17 x 3) | DoF velocities 23 | DoF accelerations x physics_dt 23
    object  141 = OBJECT_PARTS: closest 69 (23 sense points x 3) | gravity 3 | normals 69
    gvs     9 x 5 x 10 global voxel grid
    lvs     2160 = the 17 local voxel grids
    task    86 = TASK_PARTS: contact_force 57 (19 colliders x 3) | prev_action 23 | trigger_history 6

Models are sized from an env's observation spec (:func:`group_sizes`); these constants are the
defaults and the flat (deployment) layout.
"""

from __future__ import annotations

import itertools

__all__ = [
    "ACTION_SIZE",
    "FLAT_LAYOUT",
    "FLAT_SIZE",
    "FLAT_SLICES",
    "GROUP_SIZES",
    "HAND_SIZE",
    "HAND_VEC3_SPANS",
    "NORMALIZED_GROUPS",
    "OBJECT_PARTS",
    "OBS_KEYS",
    "PART_SIZES",
    "TASK_PARTS",
    "group_sizes",
]

ACTION_SIZE = 23
"""Actions: one per DoF, in the spec's action order."""
HAND_SIZE = 66 + 23 + 51 + 23 + 23
"""("obs", "hand"): positions, DoF angles, link velocities, DoF velocities, DoF accelerations (186)."""
HAND_VEC3_SPANS = ((0, 66), (89, 140))
"""Spans of ("obs", "hand") that are 3-vectors: joint/tip positions and link velocities."""
PART_SIZES = {
    "closest": 69,
    "gravity": 3,
    "normals": 69,
    "contact_force": 57,
    "prev_action": ACTION_SIZE,
    "trigger_history": 6,
}
"""Sizes of the parts the base env and the transforms write (trigger_history: the default length)."""
OBJECT_PARTS = ("closest", "gravity", "normals")
"""The concatenation order of ("obs", "object") (141 values)."""
TASK_PARTS = ("contact_force", "prev_action", "trigger_history")
"""The concatenation order of ("obs", "task") (86 values)."""
OBS_KEYS = {name: ("obs", name) for name in ("hand", "object", "gvs", "lvs", "task")}
"""The observation groups' keys: hand, object, gvs (9,5,10), lvs, task; float32."""
NORMALIZED_GROUPS = ("hand", "object", "task")
"""The groups the running normalizer standardizes (the voxel grids are in [0, 1] already)."""
GROUP_SIZES = {
    "hand": HAND_SIZE,
    "object": sum(PART_SIZES[k] for k in OBJECT_PARTS),
    "task": sum(PART_SIZES[k] for k in TASK_PARTS),
}
"""Sizes of the normalized groups with the default trigger history: hand 186, object 141, task 86."""

FLAT_LAYOUT = (
    (OBS_KEYS["hand"], HAND_SIZE, False),  # positions (3-vectors: 66), then joint-space blocks
    ("gravity", PART_SIZES["gravity"], True),
    (OBS_KEYS["gvs"], 450, False),
    (OBS_KEYS["lvs"], 2160, False),
    ("closest", PART_SIZES["closest"], True),
    ("normals", PART_SIZES["normals"], True),
    ("contact_force", PART_SIZES["contact_force"], True),
    ("trigger_history", PART_SIZES["trigger_history"], False),
    ("prev_action", PART_SIZES["prev_action"], False),
)
"""(key, size, is a list of 3-vectors) in the order of meta_hand.json's observation_layout."""
_BOUNDS = (0, *itertools.accumulate(size for _, size, _ in FLAT_LAYOUT))
FLAT_SIZE = _BOUNDS[-1]  # 3023
FLAT_SLICES = {key: slice(a, b) for (key, _, _), a, b in zip(FLAT_LAYOUT, _BOUNDS, _BOUNDS[1:])}
"""Where each key's values lie in the flat observation."""


def group_sizes(observation_spec=None, trigger_history: int = PART_SIZES["trigger_history"]) -> dict[str, int]:
    """Sizes of the normalized groups: read from an env's ``observation_spec`` when given, else
    the layout's for a ``trigger_history`` of that length (a checkpoint's config)."""
    if observation_spec is not None:
        return {name: observation_spec[OBS_KEYS[name]].shape[-1] for name in NORMALIZED_GROUPS}
    return {**GROUP_SIZES, "task": GROUP_SIZES["task"] - PART_SIZES["trigger_history"] + trigger_history}

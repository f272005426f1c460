"""The ForceGrip hand as numbers: `meta_hand.json` (copied verbatim from the spec) parsed into arrays.

Everything here is in the OVR right-handed hand frame of `meta_hand.json`: metres, radians (limits are
converted from the file's degrees), quaternions as ``[x, y, z, w]`` mapping child to parent.
Bodies are the wrist plus the 17 joint child bones, in joint order (body 0 = wrist, body 1 + j =
child of joint j). Nothing in this module knows about Newton or RL.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

__all__ = ["HandSpec", "load_hand_json", "load_hand_spec"]

TIP_NAMES = ("Hand_ThumbTip", "Hand_IndexTip", "Hand_MiddleTip", "Hand_RingTip", "Hand_PinkyTip")
DOF_FRAME_AXIS = {"twist": 0, "swingY": 1, "swingZ": 2}


@functools.lru_cache(maxsize=1)
def load_hand_json() -> dict:
    """The raw `meta_hand.json` shipped inside the package."""
    with resources.files(__package__).joinpath("meta_hand.json").open("r", encoding="utf-8") as f:
        return json.load(f)


@dataclass(frozen=True)
class HandSpec:
    """Arrays derived from `meta_hand.json` (OVR wrist frame, SI units).

    Attributes:
        joint_names: 17 joint names in joint order.
        body_names: 18 body names, wrist first then joint child bones in joint order.
        joint_parent_body: (17,) parent body index of each joint (0 = wrist).
        joint_parent_pos: (17, 3) joint anchor in the parent body frame [m].
        joint_frame_parent: (17, 4) joint frame in the parent body frame (xyzw); its +x/+y/+z are the
            twist/swingY/swingZ axes.
        joint_frame_child: (17, 4) the same joint frame in the child body frame (xyzw).
        joint_dof_axes: per joint, the joint-frame axis index (0 x, 1 y, 2 z) of each unlocked DoF in
            action order.
        body_mass: (18,) link masses [kg]; the wrist's (10 kg) is unused because the wrist is kinematic.
        dof_names: 23 DoF labels in action order.
        dof_joint: (23,) joint index of each DoF.
        dof_lower, dof_upper: (23,) joint limits [rad], relative to ForceGrip's flexed zero pose.
        zero_body_pos_in_wrist: (18, 3) body origins at the zero pose, wrist frame [m].
        zero_body_rot_in_wrist: (18, 4) body rotations at the zero pose, wrist frame (xyzw).
        capsule_names: 19 collider labels in force-observation order.
        capsule_body: (19,) body index owning each capsule.
        capsule_start, capsule_end: (19, 3) capsule segment ends in the owning body frame [m].
        capsule_radius: (19,) [m] (ForceGrip's modified radii included).
        sense_body: (23,) body index carrying each sense point (wrist, 17 joints, 5 tips).
        sense_offset: (23, 3) sense point in that body's frame [m].
        proximity_weight: (23,) proximity reward weights (sum 1).
        tip_body, tip_offset: the 5 fingertips (Thumb..Pinky), body index and offset [m].
        gvs_cells: (450, 3) global voxel cell centres in the wrist frame [m], observation order.
        gvs_shape: (9, 5, 10).
        gvs_range: occupancy range r of a GVS cell (half the cell diagonal) [m].
        lvs_cells: (2160, 3) local voxel cell centres, each in its own parent body frame [m].
        lvs_cell_body: (2160,) body index of each LVS cell's parent.
        lvs_cell_range: (2160,) occupancy range r of each LVS cell [m].
        lvs_shapes: the 17 LVS grid shapes, in observation order.
    """

    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    joint_parent_body: np.ndarray
    joint_parent_pos: np.ndarray
    joint_frame_parent: np.ndarray
    joint_frame_child: np.ndarray
    joint_dof_axes: tuple[tuple[int, ...], ...]
    body_mass: np.ndarray
    dof_names: tuple[str, ...]
    dof_joint: np.ndarray
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    zero_body_pos_in_wrist: np.ndarray
    zero_body_rot_in_wrist: np.ndarray
    capsule_names: tuple[str, ...]
    capsule_body: np.ndarray
    capsule_start: np.ndarray
    capsule_end: np.ndarray
    capsule_radius: np.ndarray
    sense_body: np.ndarray
    sense_offset: np.ndarray
    proximity_weight: np.ndarray
    tip_body: np.ndarray
    tip_offset: np.ndarray
    gvs_cells: np.ndarray
    gvs_shape: tuple[int, int, int]
    gvs_range: float
    lvs_cells: np.ndarray
    lvs_cell_body: np.ndarray
    lvs_cell_range: np.ndarray
    lvs_shapes: tuple[tuple[int, int, int], ...]

    @property
    def num_dofs(self) -> int:
        return len(self.dof_names)

    @property
    def num_bodies(self) -> int:
        return len(self.body_names)


def _grid_cells(sensor: dict) -> np.ndarray:
    """Cell centres of one voxel sensor in its parent bone frame, flattened i*Ny*Nz + j*Nz + k."""
    nx, ny, nz = sensor["grid_shape"]
    steps = sensor["index_step_vectors_in_parent_bone_m"]
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.float64)
    step = np.stack([steps["i"], steps["j"], steps["k"]], axis=0)
    return np.asarray(sensor["cell000_center_in_parent_bone_m"]) + idx @ step


@functools.lru_cache(maxsize=1)
def load_hand_spec() -> HandSpec:
    """Parse the shipped `meta_hand.json` into a :class:`HandSpec` (cached)."""
    d = load_hand_json()
    joints = d["joints"]
    body_names = ("Hand_WristRoot",) + tuple(j["child_bone"] for j in joints)
    body_index = {n: i for i, n in enumerate(body_names)}
    bones = {b["name"]: b for b in d["bones"]}

    dof_names, dof_joint, lower, upper, axes = [], [], [], [], []
    for ji, j in enumerate(joints):
        ja = []
        for dof in j["dofs"]:
            dof_names.append(dof["label"])
            dof_joint.append(ji)
            lower.append(np.deg2rad(dof["lower_limit_deg"]))
            upper.append(np.deg2rad(dof["upper_limit_deg"]))
            ja.append(DOF_FRAME_AXIS[dof["dof"]])
        axes.append(tuple(ja))
    if tuple(dof_names) != tuple(d["action_order"]):
        raise ValueError("meta_hand.json: DoF order of the joints differs from action_order")

    zero = [bones[n]["forcegrip_zero_pose"] for n in body_names]
    sense_body, sense_offset = [], []
    for sp in d["sense_points"]:
        name = sp["point"]
        if name in body_index:
            sense_body.append(body_index[name])
            sense_offset.append([0.0, 0.0, 0.0])
        else:  # a fingertip: fixed offset in its distal bone
            tip = bones[name]
            sense_body.append(body_index[tip["parent"]])
            sense_offset.append(tip["forcegrip_zero_pose"]["local_position_m"])
    tip_rows = [i for i, sp in enumerate(d["sense_points"]) if sp["point"] in TIP_NAMES]

    lvs_cells, lvs_body, lvs_range, lvs_shapes = [], [], [], []
    for s in d["lvs"]:
        c = _grid_cells(s)
        lvs_cells.append(c)
        lvs_body.append(np.full(len(c), body_index[s["parent_bone"]]))
        lvs_range.append(np.full(len(c), s["occupancy_range_m"]))
        lvs_shapes.append(tuple(s["grid_shape"]))

    caps = d["capsules"]
    return HandSpec(
        joint_names=tuple(j["name"] for j in joints),
        body_names=body_names,
        joint_parent_body=np.array([body_index[j["parent_bone"]] for j in joints]),
        joint_parent_pos=np.array([j["parent_anchor_position_in_parent_m"] for j in joints]),
        joint_frame_parent=np.array([j["joint_frame_in_parent_xyzw"] for j in joints]),
        joint_frame_child=np.array([j["joint_frame_in_child_xyzw"] for j in joints]),
        joint_dof_axes=tuple(axes),
        body_mass=np.array([d["wrist_body"]["mass_kg"]] + [j["mass_kg"] for j in joints]),
        dof_names=tuple(dof_names),
        dof_joint=np.array(dof_joint),
        dof_lower=np.array(lower),
        dof_upper=np.array(upper),
        zero_body_pos_in_wrist=np.array([z["position_in_wrist_m"] for z in zero]),
        zero_body_rot_in_wrist=np.array([z["rotation_in_wrist_xyzw"] for z in zero]),
        capsule_names=tuple(c["label"] for c in caps),
        capsule_body=np.array([body_index[c["owning_bone"]] for c in caps]),
        capsule_start=np.array([c["start_m"] for c in caps]),
        capsule_end=np.array([c["end_m"] for c in caps]),
        capsule_radius=np.array([c["radius_m"] for c in caps]),
        sense_body=np.array(sense_body),
        sense_offset=np.array(sense_offset),
        proximity_weight=np.array([sp["proximity_weight"] for sp in d["sense_points"]]),
        tip_body=np.array(sense_body)[tip_rows],
        tip_offset=np.array(sense_offset)[tip_rows],
        gvs_cells=_grid_cells(d["gvs"]),
        gvs_shape=tuple(d["gvs"]["grid_shape"]),
        gvs_range=float(d["gvs"]["occupancy_range_m"]),
        lvs_cells=np.concatenate(lvs_cells),
        lvs_cell_body=np.concatenate(lvs_body),
        lvs_cell_range=np.concatenate(lvs_range),
        lvs_shapes=tuple(lvs_shapes),
    )

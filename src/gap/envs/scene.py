"""Build the two MuJoCo scenes from Meta-World's packaged Sawyer assets with MjSpec.

Both scenes start from Meta-World's ``sawyer_push_v3.xml`` (table, Sawyer arm, mocap weld,
gripper actuators), drop its puck and goal site, and add three pushable blocks; the door
scene also adds a hinged door. The visual settings are the fast ones: no shadows,
reflections, skybox, fog or multisampling, and a 64x64 offscreen buffer. The arm's visual
meshes are simplified for rendering (`light_visual_meshes`); collision shapes are untouched.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from gap.env_ids import IMAGE_SIZE
from gap.envs.door_geometry import (
    PANEL_HALF_HEIGHT,
    PANEL_HALF_THICKNESS,
    PLATE_HALF_THICKNESS,
    DoorGeometry,
)

Scene = Literal["blocks", "door"]

BLOCK_NAMES = ("pink", "green", "blue")  # the documented order of `block_pos` rows
BLOCK_RGBA = ((1.0, 0.5, 1.0, 1.0), (0.15, 0.8, 0.15, 1.0), (0.15, 0.3, 1.0, 1.0))
BLOCK_HALF_SIZE = 0.06  # half edge in x and y (SPEC §4)
BLOCK_HALF_HEIGHT = 0.05
BLOCK_CENTRE = (0.0, 0.6)  # slide joints measure offsets from here
BLOCK_SLIDE_RANGE = 0.3
CAMERA_NAME = "gap_camera"
VISUAL_MESH_KEEP = 0.1  # fraction of faces kept in the simplified visual meshes
_SIMPLIFY_ABOVE = 1000  # faces; smaller meshes are drawn as they are
_HIDDEN_GROUP = 3  # geom group the renderer does not draw (it shows groups 0-2)

# Collision bits: blocks and the door collide with each other and with the arm
# (contype 1) but not with the table or its retaining wall, so they slide without friction
# from the tabletop; their slide joints carry damping so they stop when no longer pushed.
_OBJECT_CONTYPE = 2
_OBJECT_CONAFFINITY = 3


@dataclass(frozen=True)
class SceneIndices:
    """Addresses into qpos/qvel of the scene's movable parts."""

    block_qpos: np.ndarray  # (3, 2) qpos addresses of each block's x and y slides
    block_dofs: np.ndarray  # (3, 2) qvel addresses
    door_qpos: int | None
    door_dof: int | None
    hand_body: int


def _meta_world_base() -> mujoco.MjSpec:
    path = files("metaworld") / "assets" / "sawyer_xyz" / "sawyer_push_v3.xml"
    spec = mujoco.MjSpec.from_file(str(path))
    spec.detach_body(spec.body("obj"))
    spec.site("goal").delete()
    return spec


def _add_blocks(spec: mujoco.MjSpec) -> None:
    for name, rgba in zip(BLOCK_NAMES, BLOCK_RGBA, strict=True):
        body = spec.worldbody.add_body(
            name=f"block_{name}", pos=[BLOCK_CENTRE[0], BLOCK_CENTRE[1], BLOCK_HALF_HEIGHT]
        )
        # Meta-World's compiler takes inertia only from geom groups 4-5: give it explicitly.
        body.explicitinertial = True
        body.mass = 0.05
        body.inertia = [1e-4, 1e-4, 1e-4]
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add_joint(
                name=f"block_{name}_{axis_name}",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=axis,
                range=[-BLOCK_SLIDE_RANGE, BLOCK_SLIDE_RANGE],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=5.0,
            )
        body.add_geom(
            name=f"block_{name}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[BLOCK_HALF_SIZE, BLOCK_HALF_SIZE, BLOCK_HALF_HEIGHT],
            rgba=rgba,
            contype=_OBJECT_CONTYPE,
            conaffinity=_OBJECT_CONAFFINITY,
            group=1,
        )


def _add_door(spec: mujoco.MjSpec, door: DoorGeometry) -> None:
    """A free-standing door panel on a hinge; negative angles swing it away from the arm."""
    body = spec.worldbody.add_body(name="door", pos=[door.hinge[0], door.hinge[1], 0.0])
    body.explicitinertial = True
    body.mass = 0.3
    body.inertia = [0.01, 0.01, 0.01]
    centre = [door.pointing * door.half_length, 0.0, PANEL_HALF_HEIGHT]
    body.ipos = centre
    body.add_joint(
        name="door_hinge",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, -door.pointing],
        range=[-np.pi / 2, 0.0],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=1.0,
    )
    body.add_geom(
        name="door_panel",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[door.half_length, PANEL_HALF_THICKNESS, PANEL_HALF_HEIGHT],
        pos=centre,
        rgba=door.rgba,
        contype=_OBJECT_CONTYPE,
        conaffinity=_OBJECT_CONAFFINITY,
        group=1,
    )
    body.add_geom(
        name="door_post",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.015, PANEL_HALF_HEIGHT + 0.01, 0.0],
        pos=[0.0, 0.0, PANEL_HALF_HEIGHT + 0.01],
        rgba=(0.25, 0.25, 0.25, 1.0),
        contype=0,
        conaffinity=0,
        group=1,
    )
    if door.plate_half_width > 0:  # drawn, never touched
        body.add_geom(
            name="door_plate",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[door.half_length, door.plate_half_width, PLATE_HALF_THICKNESS],
            pos=[centre[0], 0.0, 2 * PANEL_HALF_HEIGHT + PLATE_HALF_THICKNESS],
            rgba=door.rgba,
            contype=0,
            conaffinity=0,
            group=1,
        )


def _add_camera(spec: mujoco.MjSpec) -> None:
    """A fixed camera behind the table looking down at the arm, blocks and door, upright."""
    tilt = np.radians(62.0)
    spec.worldbody.add_camera(
        name=CAMERA_NAME,
        pos=[0.0, 1.15, 1.05],
        xyaxes=[-1, 0, 0, 0, -np.sin(tilt), np.cos(tilt)],
        fovy=50.0,
    )


def _fast_visuals(spec: mujoco.MjSpec) -> None:
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = IMAGE_SIZE
    spec.visual.global_.offheight = IMAGE_SIZE
    for material in spec.materials:
        material.reflectance = 0.0


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of a binary STL, with shared corners merged."""
    data = path.read_bytes()
    count = int(np.frombuffer(data, np.uint32, 1, 80)[0])
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
    corners = np.frombuffer(data, record, count, 84)["corners"].reshape(-1, 3)
    vertices, faces = np.unique(corners, axis=0, return_inverse=True)
    return vertices, faces.reshape(-1, 3).astype(np.int32)


def light_visual_meshes(spec: mujoco.MjSpec, keep: float = VISUAL_MESH_KEEP) -> None:
    """Simplify every visual mesh of more than `_SIMPLIFY_ABOVE` faces to ``keep`` of them.

    The Sawyer's 67,000 triangles are most of a software-rendered frame (docs/envs.md, "The
    arm's meshes"); quadric decimation keeps the silhouettes. A geom that collides keeps its
    full mesh, hidden from the camera (group 3), beside a visual twin with the simplified
    one, so the physics is that of the full meshes.
    """
    import fast_simplification

    folder = Path(spec.modelfiledir) / spec.meshdir
    simplified: dict[str, str] = {}
    for mesh in list(spec.meshes):
        vertices, faces = _read_stl(folder / mesh.file)
        if len(faces) <= _SIMPLIFY_ABOVE:
            continue
        vertices, faces = fast_simplification.simplify(vertices, faces, 1.0 - keep)
        light = spec.add_mesh(name=f"{mesh.name}_visual", scale=mesh.scale)
        light.uservert = vertices.astype(np.float64).ravel().tolist()
        light.userface = faces.astype(np.int32).ravel().tolist()
        simplified[mesh.name] = light.name
    for geom in list(spec.geoms):
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or geom.meshname not in simplified:
            continue
        if geom.contype == 0 and geom.conaffinity == 0:
            geom.meshname = simplified[geom.meshname]
            continue
        geom.parent.add_geom(
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=simplified[geom.meshname],
            pos=geom.pos,
            quat=geom.quat,
            rgba=geom.rgba,
            material=geom.material,
            contype=0,
            conaffinity=0,
            group=geom.group,
        )
        geom.group = _HIDDEN_GROUP


def build_model(
    scene: Scene, door: DoorGeometry | None = None, visual_mesh_keep: float = VISUAL_MESH_KEEP
) -> tuple[mujoco.MjModel, SceneIndices]:
    """Compile the block scene, or the door scene with the panel ``door``, and return the
    model with its joint addresses; ``visual_mesh_keep`` 1 draws the arm's full meshes."""
    if scene not in ("blocks", "door"):
        raise ValueError(f"unknown scene {scene!r}; expected 'blocks' or 'door'")
    if (door is None) != (scene == "blocks"):
        raise ValueError("the door scene needs a DoorGeometry, the block scene none")
    spec = _meta_world_base()
    _add_blocks(spec)
    if door is not None:
        _add_door(spec, door)
    _add_camera(spec)
    _fast_visuals(spec)
    if visual_mesh_keep < 1.0:
        light_visual_meshes(spec, visual_mesh_keep)
    model = spec.compile()
    # Weld the mocap body to the hand with zero relative pose (Meta-World's reset_mocap_welds).
    model.eq_data[0, :] = 0.0
    model.eq_data[0, 6] = 1.0  # relative quaternion w
    model.eq_data[0, 10] = 1.0  # torque scale
    block_joints = [[model.joint(f"block_{n}_{a}") for a in "xy"] for n in BLOCK_NAMES]
    indices = SceneIndices(
        block_qpos=np.array([[j.qposadr[0] for j in pair] for pair in block_joints]),
        block_dofs=np.array([[j.dofadr[0] for j in pair] for pair in block_joints]),
        door_qpos=int(model.joint("door_hinge").qposadr[0]) if scene == "door" else None,
        door_dof=int(model.joint("door_hinge").dofadr[0]) if scene == "door" else None,
        hand_body=model.body("hand").id,
    )
    return model, indices


@functools.cache
def _compiled(scene: Scene, door: DoorGeometry | None) -> tuple[mujoco.MjModel, SceneIndices]:
    return build_model(scene, door)


def scene_model(
    scene: Scene, door: DoorGeometry | None = None
) -> tuple[mujoco.MjModel, SceneIndices]:
    """A private copy of the scene's model (compiled once per process and door: a copy
    takes about 10 ms, a compile 150-800 ms) and its joint addresses."""
    model, indices = _compiled(scene, door)
    return copy.copy(model), indices

"""The viser page of the sandbox: the world drawn live, and the panel that drives it.

:class:`SceneView` puts the parts together, the way mjlab's viewer splits its own (a loop, the
scene, the controls, a plotter): :class:`WorldDrawing` (here) draws the robot and its marks,
``objects.py`` the editable obstacles and targets, ``camera.py`` the camera, ``panel.py`` the
status, playback and maps, ``training.py`` the runs and their curves (``curves.py``). Every part
reads the world loop's snapshots on its frame thread (:meth:`SceneView.update`) and sends edits
through the :class:`Sandbox`; none of them owns world state.

Drawn: the ground grid; the robot (hexagonal body plate, the eighteen actuators as cylinders -- u1 to
knee, u2 to s2, u3 to s3 --, the six lower legs knee to foot, the feet) in batched meshes updated in
place every frame; the current target; the body's trail and the last footholds coloured by leg
(paper Fig. 4), as many as the panel's *Trail* slider keeps; on demand the height map the policy
sees (the observation's cells, placed with the pose it was taken at), the true terrain beside it, or
both: with noisy perception the two differ by the pose estimate's drift, the depth noise and the
cells the camera did not see.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from hexsandbox.app.camera import CameraControl
from hexsandbox.app.loop import Snapshot
from hexsandbox.app.objects import LOW_COLOR, LOW_MAX, TALL_COLOR, ObjectEditor
from hexsandbox.app.panel import ControlPanel
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.training import TrainingPanel
from hexsandbox.core.robot import leg_points, load_robot
from hexsandbox.world.gait import rpy_to_matrix
from hexsandbox.world.heightmap import cell_centers

LEG_COLORS = np.array(
    [(230, 80, 60), (240, 150, 40), (200, 200, 50), (60, 140, 230), (90, 90, 220), (160, 80, 200)]
)
ACTUATOR_RADIUS = 0.035  # drawn radius of an actuator [m]
SHANK_RADIUS = 0.025  # drawn radius of the lower leg [m]
FOOT_RADIUS = 0.04  # [m]
BODY_THICKNESS = 0.08  # [m]
STATUS_PERIOD_S = 0.25  # status text and curves refresh period [s]
GROUND_COLOR = (120, 180, 255)  # a height-map cell of bare ground
UNKNOWN_COLOR = (220, 40, 220)  # a cell the robot's camera did not see (noisy perception)
TRUTH_SHADE = 0.6  # the true height map's colours, darker than the belief's


def _unit_cylinder() -> trimesh.Trimesh:
    """Radius 1, height 1 along z, centred: scaled per instance to (r, r, length)."""
    return trimesh.creation.cylinder(radius=1.0, height=1.0, sections=12)


def _segments_to_instances(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """Cylinder instances for segments ``a -> b`` ``(S, 3)``: positions ``(S, 3)``, wxyz ``(S, 4)``
    (the rotation carrying +z onto the segment) and scales ``(S, 3)``."""
    d = b - a
    length = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(length, 1e-9)[:, None]
    q = np.stack([1.0 + u[:, 2], -u[:, 1], u[:, 0], np.zeros(len(u))], -1)  # half-way quaternion z -> u
    flip = q[:, 0] < 1e-6  # u == -z: any half turn about a horizontal axis
    q[flip] = (0.0, 1.0, 0.0, 0.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    scales = np.stack([np.full(len(u), radius), np.full(len(u), radius), length], -1)
    return (a + b) / 2, q, scales


def _hexagon_plate(hips_xy: np.ndarray, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(12, 3)`` and faces of a plate through the hips, sorted round the centre."""
    order = np.argsort(np.arctan2(hips_xy[:, 1], hips_xy[:, 0]))
    ring = hips_xy[order] * 1.08  # a little beyond the joints, so that they sit on the plate
    top = np.concatenate([ring, np.full((6, 1), thickness / 2)], 1)
    bottom = np.concatenate([ring, np.full((6, 1), -thickness / 2)], 1)
    verts = np.concatenate([top, bottom, [[0, 0, thickness / 2], [0, 0, -thickness / 2]]])
    faces = []
    for i in range(6):
        j = (i + 1) % 6
        faces += [(12, i, j), (13, 6 + j, 6 + i), (i, 6 + i, 6 + j), (i, 6 + j, j)]
    return verts.astype(np.float32), np.array(faces, dtype=np.uint32)


def recent_marks(snap: Snapshot, footholds: int) -> tuple[np.ndarray, np.ndarray]:
    """The trail ``(K, 3)`` and footholds ``(C, 3)`` to draw: the last ``footholds`` footholds and
    the body positions of the steps that put them down (three footholds a step)."""
    return snap.trail[-max(1, footholds // 3):], snap.contacts[-max(1, footholds):]


class WorldDrawing:
    """The robot, the current target, the trail and footholds, the height map."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.robot = load_robot()
        self._trail_key: tuple[int, bool, int] = (-1, False, 0)
        self._height_map_key: tuple[int, str | None] = (0, None)
        sc = server.scene
        sc.add_grid("/ground", width=60.0, height=60.0, cell_size=0.5, section_size=5.0, plane="xy")
        verts, faces = _hexagon_plate(self.robot.hips[:, :2], BODY_THICKNESS)
        self.body = sc.add_mesh_simple("/robot/body", verts, faces, color=(110, 120, 135), flat_shading=True)
        cyl = _unit_cylinder()
        q18, q6 = np.tile([1.0, 0, 0, 0], (18, 1)), np.tile([1.0, 0, 0, 0], (6, 1))
        act_colors = np.repeat(LEG_COLORS[None], 3, 0).reshape(18, 3)
        self.actuators = sc.add_batched_meshes_simple(
            "/robot/actuators", cyl.vertices, cyl.faces, q18, np.zeros((18, 3)),
            batched_scales=np.ones((18, 3)), batched_colors=act_colors, lod="off",
        )  # fmt: skip
        self.shanks = sc.add_batched_meshes_simple(
            "/robot/shanks", cyl.vertices, cyl.faces, q6, np.zeros((6, 3)),
            batched_scales=np.ones((6, 3)), batched_colors=(70, 70, 80), lod="off",
        )  # fmt: skip
        ball = trimesh.creation.icosphere(subdivisions=2, radius=FOOT_RADIUS)
        self.feet = sc.add_batched_meshes_simple(
            "/robot/feet", ball.vertices, ball.faces, q6, np.zeros((6, 3)), batched_colors=LEG_COLORS,
            lod="off",
        )  # fmt: skip
        cloud = dict(points=np.zeros((1, 3)), precision="float32", visible=False)
        self.trail = sc.add_point_cloud("/trail", colors=(60, 60, 60), point_size=0.05, **cloud)  # type: ignore[arg-type]
        self.contacts = sc.add_point_cloud("/contacts", colors=(0, 0, 0), point_size=0.07, **cloud)  # type: ignore[arg-type]
        self.heights = sc.add_point_cloud("/height_map", colors=(0, 0, 0), point_size=0.04, **cloud)  # type: ignore[arg-type]
        # The truth's dots are larger, under the belief's: where both agree one dot shows, a ring elsewhere.
        self.true_heights = sc.add_point_cloud("/height_map_true", colors=(0, 0, 0), point_size=0.07, **cloud)  # type: ignore[arg-type]
        self.current_target = sc.add_icosphere(
            "/current_target", radius=0.18, color=(30, 200, 90), position=(0.0, 0.0, 0.18)
        )

    def update(self, snap: Snapshot, show_trail: bool, footholds: int, heights: str | None) -> None:
        """Draw ``snap``; ``heights``: which height maps (``panel.HEIGHT_VIEWS``), None for none."""
        pose = snap.body_pose
        pts = self.robot_points(snap)
        a = np.concatenate([pts["u1"], pts["u2"], pts["u3"]])
        b = np.concatenate([pts["knee"], pts["s2"], pts["s3"]])
        act = _segments_to_instances(a, b, ACTUATOR_RADIUS)
        shank = _segments_to_instances(pts["knee"], pts["foot"], SHANK_RADIUS)
        self.body.position = pose[:3]
        self.body.wxyz = vtf.SO3.from_matrix(rpy_to_matrix(pose[3:])).wxyz
        self.actuators.batched_positions, self.actuators.batched_wxyzs, self.actuators.batched_scales = act
        self.shanks.batched_positions, self.shanks.batched_wxyzs, self.shanks.batched_scales = shank
        self.feet.batched_positions = pts["foot"]
        self.current_target.position = (snap.target[0], snap.target[1], 0.18)
        key = (snap.trail_version, show_trail, footholds)
        if key != self._trail_key:
            self._trail_key = key
            self._draw_marks(snap, show_trail, footholds)
        self._draw_height_maps(snap, heights)

    def robot_points(self, snap: Snapshot) -> dict[str, np.ndarray]:
        """Joint points of every leg in the world, each ``(6, 3)`` [m]."""
        rot = rpy_to_matrix(snap.body_pose[3:])
        return {k: v @ rot.T + snap.body_pose[:3] for k, v in leg_points(self.robot, snap.feet_body).items()}

    def _draw_marks(self, snap: Snapshot, show: bool, footholds: int) -> None:
        trail, contacts = recent_marks(snap, footholds)
        show = show and len(trail) > 0
        self.trail.visible = show
        self.contacts.visible = show and len(contacts) > 0
        if show:
            self.trail.points = np.concatenate([trail[:, :2], np.full((len(trail), 1), 0.02)], 1).astype(
                np.float32
            )  # on the ground, under the body
        if self.contacts.visible:
            self.contacts.points = np.concatenate(
                [contacts[:, :2], np.full((len(contacts), 1), 0.01)], 1
            ).astype(np.float32)
            self.contacts.colors = LEG_COLORS[contacts[:, 2].astype(int)].astype(np.uint8)

    def _draw_height_maps(self, snap: Snapshot, view: str | None) -> None:
        """The belief (the policy's height map, unseen cells marked) and the truth (the terrain round
        the true pose), each placed with the true pose: what the policy reads at a body-frame cell
        beside what its foot would find there."""
        belief, truth = view in ("belief", "both"), view in ("truth", "both")
        for cloud, show in ((self.heights, belief), (self.true_heights, truth)):
            if cloud.visible != show:
                cloud.visible = show
        key = (id(snap.height_map), view)
        if view is None or key == self._height_map_key:
            return
        self._height_map_key = key
        x, y, yaw = snap.height_map_pose[[0, 1, 5]]
        cells = np.concatenate([g.reshape(-1, 2) for g in cell_centers()])  # (1744, 2) in BCS, obs order
        c, s = math.cos(yaw), math.sin(yaw)
        wx = x + c * cells[:, 0] - s * cells[:, 1]
        wy = y + s * cells[:, 0] + c * cells[:, 1]
        if belief:
            h = snap.height_map.astype(np.float64)
            self.heights.points = np.stack([wx, wy, h + 0.02], -1).astype(np.float32)
            unknown = np.zeros(len(h), bool) if snap.belief is None else snap.belief.unknown
            colors = np.where(unknown[:, None], UNKNOWN_COLOR, _height_colors(h))
            self.heights.colors = colors.astype(np.uint8)
        if truth:  # with exact perception the policy's map is the truth
            h = (snap.height_map if snap.belief is None else snap.belief.true_height_map).astype(np.float64)
            self.true_heights.points = np.stack([wx, wy, h + 0.005], -1).astype(np.float32)
            self.true_heights.colors = (_height_colors(h) * TRUTH_SHADE).astype(np.uint8)


def _height_colors(h: np.ndarray) -> np.ndarray:
    """``(C, 3)`` colours of heights ``h`` ``(C,)`` [m]: ground, low obstacle, tall obstacle."""
    return np.where(h[:, None] <= 0.0, GROUND_COLOR, np.where(h[:, None] <= LOW_MAX, LOW_COLOR, TALL_COLOR))


class SceneView:
    """Builds the scene and panel on ``server`` and keeps them in step with ``sandbox``."""

    def __init__(self, server: viser.ViserServer, sandbox: Sandbox) -> None:
        self.server = server
        self.sb = sandbox
        snap = sandbox.snapshot()
        self.frames_pushed = 0  # frames drawn since start (the bench's scene update rate)
        self._last_status = 0.0
        self.drawing = WorldDrawing(server)
        self.objects = ObjectEditor(server, sandbox)
        self.camera = CameraControl(server, snap)
        self.panel = ControlPanel(server, sandbox, snap)
        self.training = TrainingPanel(server, sandbox, on_policies=self.panel.refresh_policies)

        gui = server.gui
        gui.configure_theme(control_width="large")
        gui.main_panel.dock_right()  # the canvas is the window left of the panel: nothing hides behind it
        self.panel.build_status(gui)
        with gui.add_folder("Playback"):
            self.panel.build_playback(gui)
        with gui.add_folder("Camera"):
            self.camera.build_panel(gui)
        with gui.add_folder("Edit"):
            self.objects.build_panel(gui)
        with gui.add_folder("Map", expand_by_default=False):
            self.panel.build_maps(gui)
        with gui.add_folder("Training", expand_by_default=False):
            self.training.build_panel(gui)
        sandbox.loop.add_listener(self.update)

    def update(self, snap: Snapshot) -> None:
        """One frame (the world loop's frame thread)."""
        p = self.panel
        with self.server.atomic():
            heights = str(p.height_view.value) if p.show_heights.value else None
            self.drawing.update(snap, bool(p.show_trail.value), int(p.trail_footholds.value), heights)
            self.objects.update(snap)
        self.camera.update(snap)
        self.frames_pushed += 1
        refresh = snap.time - self._last_status >= STATUS_PERIOD_S
        if refresh:
            self._last_status = snap.time
        p.update(snap, refresh)
        if refresh:
            self.training.refresh()

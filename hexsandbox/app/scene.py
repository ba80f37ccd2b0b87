"""The viser scene and its control panel: the world drawn live, and every control of the sandbox.

Drawn: the ground grid; the robot (hexagonal body plate, the eighteen actuators as cylinders -- u1 to
knee, u2 to s2, u3 to s3 --, the six lower legs knee to foot, the feet) in batched meshes updated in
place every frame; obstacles coloured low (steppable, <= 0.10 m) or tall; targets with their 0.5 m
reach ring; the body's trail and the footholds coloured by leg (paper Fig. 4); on demand the height
map the policy sees (the observation's cells, placed with the pose it was taken at).

Editing: click the ground to mark a point, then *Add cylinder / wall / target* places it there (no
mark: ahead of the robot). Click an object to select it: its XY gizmo appears for dragging, and the
panel's fields edit its sizes and yaw. Every edit goes through :class:`Sandbox` -- validated, saved,
applied at the policy's next step; a refused one snaps back and says why in a notification.

All updates come from the world loop's frame thread (:meth:`SceneView.update`); the GUI callbacks
run on viser's thread pool and only call the sandbox.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from hexsandbox.app.loop import SPEEDS, EditError, MapItem, Snapshot
from hexsandbox.app.runs import CONFIGS, MAX_MINUTES, REWARDS, RunError, RunInfo, RunRequest
from hexsandbox.app.sandbox import PolicyError, Sandbox, item_fields
from hexsandbox.app.store import StoreError
from hexsandbox.core.maps import Cylinder, MapError, Wall, builtin_map, builtin_map_names
from hexsandbox.core.robot import leg_points, load_robot
from hexsandbox.world.gait import rpy_to_matrix
from hexsandbox.world.heightmap import cell_centers

LOW_MAX = 0.10  # obstacles up to this height are steppable [m]
LOW_COLOR = (235, 170, 50)
TALL_COLOR = (150, 55, 60)
TARGET_COLOR = (40, 170, 90)
LEG_COLORS = np.array(
    [(230, 80, 60), (240, 150, 40), (200, 200, 50), (60, 140, 230), (90, 90, 220), (160, 80, 200)]
)
ACTUATOR_RADIUS = 0.035  # drawn radius of an actuator [m]
SHANK_RADIUS = 0.025  # drawn radius of the lower leg [m]
FOOT_RADIUS = 0.04  # [m]
BODY_THICKNESS = 0.08  # [m]
STATUS_PERIOD_S = 0.25  # status text and curves refresh period [s]
CURVE_POINTS = 3000  # points kept per training curve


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


def ground_point(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where a click ray meets the ground z = 0, or None when it points away from it."""
    oz, dz = origin[2], direction[2]
    if abs(dz) < 1e-9 or -oz / dz <= 0:
        return None
    t = -oz / dz
    return origin[0] + t * direction[0], origin[1] + t * direction[1]


class SceneView:
    """Builds the scene and panel on ``server`` and keeps them in step with ``sandbox``."""

    def __init__(self, server: viser.ViserServer, sandbox: Sandbox) -> None:
        self.server = server
        self.sb = sandbox
        self.robot = load_robot()
        self._nodes: dict[int, tuple[MapItem, viser.TransformControlsHandle]] = {}
        self._map_version = -1
        self._trail_version = -1
        self._height_map_id = 0
        self._selected: int | None = None
        self._click_xy: tuple[float, float] | None = None
        self._event_step = 0
        self._last_status = 0.0
        self._status_text = ""
        self._run_name: str | None = None
        self._run_offset = 0
        self._curves: dict[str, list[float]] = {}
        self._last_eval: dict[str, Any] | None = None  # the run's latest validation line
        self.frames_pushed = 0  # frames drawn since start (the bench's scene update rate)

        self._build_scene()
        self._build_panel()
        sandbox.loop.add_listener(self.update)
        sandbox.run_listeners.append(self._run_ended)

    # --- building ---------------------------------------------------------------------------

    def _build_scene(self) -> None:
        sc = self.server.scene
        self.server.initial_camera.position = (-3.2, -3.8, 3.0)
        self.server.initial_camera.look_at = (1.2, 0.0, 0.3)
        sc.add_grid("/ground", width=60.0, height=60.0, cell_size=0.5, section_size=5.0, plane="xy")
        verts, faces = _hexagon_plate(self.robot.hips[:, :2], BODY_THICKNESS)
        self.body = sc.add_mesh_simple("/robot/body", verts, faces, color=(110, 120, 135), flat_shading=True)
        cyl = _unit_cylinder()
        n18, n6 = np.zeros((18, 3)), np.zeros((6, 3))
        unit_q18 = np.tile([1.0, 0, 0, 0], (18, 1))
        unit_q6 = np.tile([1.0, 0, 0, 0], (6, 1))
        act_colors = np.repeat(LEG_COLORS[None], 3, 0).reshape(18, 3)
        self.actuators = sc.add_batched_meshes_simple(
            "/robot/actuators",
            cyl.vertices,
            cyl.faces,
            unit_q18,
            n18,
            batched_scales=np.ones((18, 3)),
            batched_colors=act_colors,
            lod="off",
        )
        self.shanks = sc.add_batched_meshes_simple(
            "/robot/shanks",
            cyl.vertices,
            cyl.faces,
            unit_q6,
            n6,
            batched_scales=np.ones((6, 3)),
            batched_colors=(70, 70, 80),
            lod="off",
        )
        ball = trimesh.creation.icosphere(subdivisions=2, radius=FOOT_RADIUS)
        self.feet = sc.add_batched_meshes_simple(
            "/robot/feet", ball.vertices, ball.faces, unit_q6, n6, batched_colors=LEG_COLORS, lod="off"
        )
        self.trail = sc.add_point_cloud(
            "/trail",
            np.zeros((1, 3)),
            colors=(60, 60, 60),
            point_size=0.05,
            precision="float32",
            visible=False,
        )
        self.contacts = sc.add_point_cloud(
            "/contacts",
            np.zeros((1, 3)),
            colors=(0, 0, 0),
            point_size=0.07,
            precision="float32",
            visible=False,
        )
        self.heights = sc.add_point_cloud(
            "/height_map",
            np.zeros((1, 3)),
            colors=(0, 0, 0),
            point_size=0.04,
            precision="float32",
            visible=False,
        )
        self.current_target = sc.add_icosphere(
            "/current_target", radius=0.18, color=(30, 200, 90), position=(0.0, 0.0, 0.18)
        )
        self.click_mark = sc.add_cylinder(
            "/click_mark", radius=0.08, height=0.01, color=(40, 120, 255), visible=False
        )

        @sc.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            xy = ground_point(event.ray_origin, event.ray_direction)
            if xy is not None:
                self._click_xy = xy
                self.click_mark.position = (xy[0], xy[1], 0.005)
                self.click_mark.visible = True

    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.status = gui.add_markdown("Starting...")
        with gui.add_folder("Playback"):
            buttons = gui.add_button_group("Playback", ("Play", "Pause", "Step", "Reset"))
            buttons.on_click(lambda e: self._safe(e.client, self.sb.playback, e.target.value.lower()))
            speed = gui.add_slider("Speed", min=SPEEDS[0], max=4.0, step=0.05, initial_value=1.0)
            speed.on_update(
                lambda e: e.client and self._safe(e.client, self.sb.playback, "speed", speed.value)
            )
            self.policy_menu = gui.add_dropdown(
                "Policy", self.sb.policy_names(), initial_value=self.sb.snapshot().policy
            )
            self.policy_menu.on_update(self._policy_changed)
            self.show_heights = gui.add_checkbox("Show height map", False)
            self.show_trail = gui.add_checkbox("Show trail and footholds", True)
        with gui.add_folder("Edit"):
            gui.add_markdown("Click the ground to mark a spot; click an object to select it.")
            for kind in ("cylinder", "wall", "target"):
                b = gui.add_button(f"Add {kind}")
                b.on_click(lambda e, kind=kind: self._add(e.client, kind))
            self.sel_label = gui.add_markdown("*Nothing selected*")
            self.fields = {
                "radius": gui.add_number("Radius [m]", 0.25, min=0.01, max=5.0, step=0.01),
                "length": gui.add_number("Length [m]", 1.5, min=0.01, max=20.0, step=0.05),
                "thickness": gui.add_number("Thickness [m]", 0.15, min=0.01, max=5.0, step=0.01),
                "height": gui.add_number("Height [m]", 0.5, min=0.01, max=5.0, step=0.01),
                "yaw": gui.add_number("Yaw [deg]", 0.0, min=-360.0, max=360.0, step=5.0),
            }
            for name, handle in self.fields.items():
                handle.visible = False
                handle.on_update(lambda e, name=name: self._field_changed(e, name))
            self.delete_button = gui.add_button("Delete selected", color="red", visible=False)
            self.delete_button.on_click(lambda e: self._delete(e.client))
            gui.add_button("Clear all").on_click(lambda e: self._safe(e.client, self.sb.clear))
        with gui.add_folder("Map", expand_by_default=False):
            self.map_name = gui.add_text("Name", "my-map")
            gui.add_button("Save by name").on_click(lambda e: self._save_named(e.client))
            self.map_menu = gui.add_dropdown("Saved / shipped", self._map_choices())
            gui.add_button("Load").on_click(lambda e: self._load_named(e.client))
            upload = gui.add_upload_button("Upload map file", mime_type="application/json")
            upload.on_upload(lambda e: self._upload(e.client, upload.value.content))
            gui.add_button("Download map file").on_click(
                lambda e: (
                    e.client
                    and e.client.send_file_download("map.json", self.sb.snapshot().map.to_json().encode())
                )
            )
        with gui.add_folder("Training", expand_by_default=False):
            self.run_config = gui.add_dropdown("Config", CONFIGS, initial_value="fast")
            self.run_reward = gui.add_dropdown("Reward", REWARDS, initial_value="paper")
            self.run_minutes = gui.add_slider(
                "Minutes", min=1.0, max=MAX_MINUTES, step=1.0, initial_value=5.0
            )
            gui.add_button("Start run").on_click(lambda e: self._start_run(e.client))
            gui.add_button("Stop run").on_click(lambda e: self._stop_run(e.client))
            self.run_status = gui.add_markdown("*No run yet*")
            def curves(title: str, x: str, *lines: tuple[str, str]) -> viser.GuiUplotHandle:
                series = ({"label": x}, *({"label": label, "stroke": color} for label, color in lines))
                empty = tuple(np.zeros(0) for _ in series)
                return gui.add_uplot(empty, series, title=title, scales={"x": {"time": False}}, aspect=1.6)

            self.plot_return = curves(
                "Episode return", "episode", ("return", "blue"), ("eq. 1 return", "green")
            )
            self.plot_targets = curves(
                "Targets reached / clashes", "episode", ("targets", "green"), ("clashes (all)", "red")
            )
            self.plot_loss = curves("Losses", "update", ("critic loss", "red"), ("actor loss", "blue"))

    # --- per frame (the world loop's frame thread) -----------------------------------------------

    def update(self, snap: Snapshot) -> None:
        pose = snap.body_pose
        rot = rpy_to_matrix(pose[3:])
        pts = self.robot_points(snap)
        a = np.concatenate([pts["u1"], pts["u2"], pts["u3"]])
        b = np.concatenate([pts["knee"], pts["s2"], pts["s3"]])
        act = _segments_to_instances(a, b, ACTUATOR_RADIUS)
        shank = _segments_to_instances(pts["knee"], pts["foot"], SHANK_RADIUS)
        with self.server.atomic():
            self.body.position = pose[:3]
            self.body.wxyz = vtf.SO3.from_matrix(rot).wxyz
            self.actuators.batched_positions, self.actuators.batched_wxyzs, self.actuators.batched_scales = (
                act
            )
            self.shanks.batched_positions, self.shanks.batched_wxyzs, self.shanks.batched_scales = shank
            self.feet.batched_positions = pts["foot"]
            self.current_target.position = (snap.target[0], snap.target[1], 0.18)
            if snap.map_version != self._map_version:
                self._sync_objects(snap)
            if snap.trail_version != self._trail_version or self.trail.visible != self.show_trail.value:
                self._draw_marks(snap)
            self._draw_height_map(snap)
        self.frames_pushed += 1
        if snap.counters.last_event_step != self._event_step:
            self._event_step = snap.counters.last_event_step
            self._announce(snap)
        if snap.time - self._last_status >= STATUS_PERIOD_S:
            self._last_status = snap.time
            self._refresh_status(snap)
            self._refresh_curves()

    def robot_points(self, snap: Snapshot) -> dict[str, np.ndarray]:
        """Joint points of every leg in the world, each ``(6, 3)`` [m]."""
        rot = rpy_to_matrix(snap.body_pose[3:])
        return {k: v @ rot.T + snap.body_pose[:3] for k, v in leg_points(self.robot, snap.feet_body).items()}

    def _draw_marks(self, snap: Snapshot) -> None:
        self._trail_version = snap.trail_version
        show = bool(self.show_trail.value) and len(snap.trail) > 0
        self.trail.visible = show
        self.contacts.visible = show and len(snap.contacts) > 0
        if show:
            trail = snap.trail.copy()
            trail[:, 2] = 0.02  # drawn on the ground, under the body
            self.trail.points = trail.astype(np.float32)
        if self.contacts.visible:
            c = snap.contacts
            self.contacts.points = np.concatenate([c[:, :2], np.full((len(c), 1), 0.01)], 1).astype(
                np.float32
            )
            self.contacts.colors = LEG_COLORS[c[:, 2].astype(int)].astype(np.uint8)

    def _draw_height_map(self, snap: Snapshot) -> None:
        show = bool(self.show_heights.value)
        if self.heights.visible != show:
            self.heights.visible = show
        if not show or id(snap.height_map) == self._height_map_id:
            return
        self._height_map_id = id(snap.height_map)
        x, y, yaw = snap.height_map_pose[[0, 1, 5]]
        cells = np.concatenate([g.reshape(-1, 2) for g in cell_centers()])  # (1744, 2) in BCS, obs order
        c, s = math.cos(yaw), math.sin(yaw)
        wx = x + c * cells[:, 0] - s * cells[:, 1]
        wy = y + s * cells[:, 0] + c * cells[:, 1]
        h = snap.height_map.astype(np.float64)
        self.heights.points = np.stack([wx, wy, h + 0.01], -1).astype(np.float32)
        colors = np.where(
            h[:, None] <= 0.0, (120, 180, 255), np.where(h[:, None] <= LOW_MAX, LOW_COLOR, TALL_COLOR)
        )
        self.heights.colors = colors.astype(np.uint8)

    # --- objects --------------------------------------------------------------------------------

    def _sync_objects(self, snap: Snapshot) -> None:
        self._map_version = snap.map_version
        current = dict(snap.objects)
        for obj_id in list(self._nodes):
            item, tc = self._nodes[obj_id]
            new = current.get(obj_id)
            if new is None or _shape_key(new) != _shape_key(item):
                tc.remove()
                del self._nodes[obj_id]
            elif new != item:
                tc.position = (new.x, new.y, 0.0)
                self._nodes[obj_id] = (new, tc)
        for obj_id, item in current.items():
            if obj_id not in self._nodes:
                self._nodes[obj_id] = (item, self._add_node(obj_id, item))
        if self._selected is not None and self._selected not in current:
            self._selected = None
        self._show_selection()

    def _add_node(self, obj_id: int, item: MapItem) -> viser.TransformControlsHandle:
        sc = self.server.scene
        name = f"/objects/o{obj_id}"
        selected = obj_id == self._selected
        tc = sc.add_transform_controls(
            name,
            scale=0.8,
            active_axes=(True, True, False),
            disable_rotations=True,
            disable_axes=not selected,
            disable_sliders=not selected,
            depth_test=False,
            position=(item.x, item.y, 0.0),
        )
        if isinstance(item, Cylinder):
            color = LOW_COLOR if item.height <= LOW_MAX else TALL_COLOR
            shapes = [
                sc.add_cylinder(
                    f"{name}/shape",
                    radius=item.radius,
                    height=item.height,
                    color=color,
                    position=(0.0, 0.0, item.height / 2),
                )
            ]
        elif isinstance(item, Wall):
            color = LOW_COLOR if item.height <= LOW_MAX else TALL_COLOR
            shapes = [
                sc.add_box(
                    f"{name}/shape",
                    dimensions=(item.length, item.thickness, item.height),
                    color=color,
                    wxyz=vtf.SO3.from_z_radians(item.yaw).wxyz,
                    position=(0.0, 0.0, item.height / 2),
                )
            ]
        else:
            shapes = [
                sc.add_cylinder(
                    f"{name}/shape",
                    radius=0.5,
                    height=0.01,
                    color=TARGET_COLOR,
                    opacity=0.35,
                    position=(0.0, 0.0, 0.005),
                ),
                sc.add_cylinder(
                    f"{name}/pole", radius=0.03, height=0.5, color=TARGET_COLOR, position=(0, 0, 0.25)
                ),
            ]
        for shape in shapes:
            shape.on_click(lambda e, obj_id=obj_id: self._select(obj_id))

        @tc.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                self._moved(event.client, obj_id, tc)

        return tc

    def _select(self, obj_id: int | None) -> None:
        self._selected = obj_id
        self._show_selection()

    def _show_selection(self) -> None:
        for obj_id, (_, tc) in self._nodes.items():
            on = obj_id == self._selected
            if tc.disable_axes == on:
                tc.disable_axes = tc.disable_sliders = not on
        if self._selected is None:
            self.sel_label.content = "*Nothing selected*"
            for h in self.fields.values():
                h.visible = False
            self.delete_button.visible = False
            return
        item = self._nodes[self._selected][0]
        fields = item_fields(item)
        self.sel_label.content = (
            f"**Selected:** {fields['kind']} #{self._selected} at ({item.x:.2f}, {item.y:.2f})"
        )
        for name, h in self.fields.items():
            h.visible = name in fields
            if name in fields:
                h.value = round(math.degrees(fields[name]), 1) if name == "yaw" else round(fields[name], 3)
        self.delete_button.visible = True

    # --- callbacks (viser's thread pool) ---------------------------------------------------------

    def _safe(self, client: viser.ClientHandle | None, fn: Any, *args: Any) -> Any:
        """Call the sandbox; a refusal becomes a notification to the client that asked."""
        try:
            return fn(*args)
        except (EditError, MapError, StoreError, PolicyError, RunError, KeyError) as e:
            msg = e.args[0] if isinstance(e, KeyError) else str(e)
            if client is not None:
                client.add_notification("Refused", msg, color="red", auto_close_seconds=6.0)
            return None

    def _add(self, client: viser.ClientHandle | None, kind: str) -> None:
        fields: dict[str, Any] = {}
        if self._click_xy is not None:
            fields = {"x": round(self._click_xy[0], 3), "y": round(self._click_xy[1], 3)}
        obj = self._safe(client, self.sb.add_object, kind, fields)
        if obj is not None:
            self._click_xy = None
            self.click_mark.visible = False
            self._selected = obj["id"]  # shown as selected once its node exists (next frame)
            self._map_version = -1

    def _moved(
        self, client: viser.ClientHandle | None, obj_id: int, tc: viser.TransformControlsHandle
    ) -> None:
        x, y = (round(float(v), 3) for v in tc.position[:2])
        if self._safe(client, self.sb.update_object, obj_id, {"x": x, "y": y}) is None:
            item = self._nodes[obj_id][0] if obj_id in self._nodes else None
            if item is not None:
                tc.position = (item.x, item.y, 0.0)  # snap back: nothing was changed

    def _field_changed(self, event: viser.GuiEvent, name: str) -> None:
        if event.client is None or self._selected is None:  # our own write, or nothing selected
            return
        value = float(event.target.value)
        change = {name: math.radians(value) if name == "yaw" else value}
        if self._safe(event.client, self.sb.update_object, self._selected, change) is None:
            self._show_selection()  # the fields go back to the object's values

    def _delete(self, client: viser.ClientHandle | None) -> None:
        if self._selected is not None:
            self._safe(client, self.sb.delete_object, self._selected)

    def _policy_changed(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        name = self.policy_menu.value
        if (
            self._safe(event.client, self.sb.set_policy, name) is not None
            or self.sb.snapshot().policy == name
        ):
            event.client.add_notification("Policy", f"{name} is in control", auto_close_seconds=3.0)

    def _map_choices(self) -> tuple[str, ...]:
        return tuple(self.sb.store.list_maps()) + tuple(f"shipped:{n}" for n in builtin_map_names())

    def _save_named(self, client: viser.ClientHandle | None) -> None:
        if self._safe(client, self.sb.save_map_as, self.map_name.value) is not None:
            self.map_menu.options = self._map_choices()
            if client is not None:
                client.add_notification("Saved", f"map {self.map_name.value!r}", auto_close_seconds=3.0)

    def _load_named(self, client: viser.ClientHandle | None) -> None:
        choice = self.map_menu.value
        if choice.startswith("shipped:"):
            self._safe(client, self.sb.load_map, builtin_map(choice.split(":", 1)[1]))
        else:
            self._safe(client, self.sb.load_named_map, choice)

    def _upload(self, client: viser.ClientHandle | None, content: bytes) -> None:
        try:
            data = json.loads(content.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            if client is not None:
                client.add_notification(
                    "Refused", f"not a JSON map file: {e}", color="red", auto_close_seconds=6.0
                )
            return
        self._safe(client, self.sb.load_map, data)

    def _start_run(self, client: viser.ClientHandle | None) -> None:
        request = RunRequest(self.run_config.value, self.run_reward.value, float(self.run_minutes.value))
        info = self._safe(client, self.sb.start_run, request)
        if info is not None:
            self._follow_run(info.name)

    def _stop_run(self, client: viser.ClientHandle | None) -> None:
        active = self.sb.runs.active()
        if active is not None:
            self._safe(client, self.sb.runs.stop, active.name)

    def _run_ended(self, info: RunInfo) -> None:
        self.policy_menu.options = self.sb.policy_names()
        if info.status == "failed":
            title, body, color = "Training run failed", f"{info.name}: {info.error}", "red"
        else:
            title, body, color = (
                "Training run ended",
                f"{info.name} {info.status}; policy: {info.policy}",
                "green",
            )
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color=color, auto_close_seconds=15.0)

    # --- status and curves ------------------------------------------------------------------------

    def _announce(self, snap: Snapshot) -> None:
        c = snap.counters
        if c.last_event in (None, "target"):
            return
        body = f"{c.last_detail or c.last_event} (step {c.last_event_step}); the robot starts over."
        for client in self.server.get_clients().values():
            client.add_notification(f"Clash: {c.last_event}", body, color="orange", auto_close_seconds=5.0)

    def _refresh_status(self, snap: Snapshot) -> None:
        c = snap.counters
        perf = self.sb.loop.latency_stats()
        clashes = " · ".join(f"{k} {v}" for k, v in c.clashes.items())
        last = "—" if c.last_event is None else f"**{c.last_event}** at step {c.last_event_step}"
        if c.last_detail:
            last += f": {c.last_detail}"
        text = (
            f"**Step** {c.step} · episode {c.episode} ({c.episode_steps} steps) · "
            f"{'playing' if snap.playing else 'paused'} ×{snap.speed:g} · policy `{snap.policy}`\n\n"
            f"**Targets** {c.targets_reached} this episode, {c.targets_total} in all · "
            f"**Clashes** {clashes}\n\n"
            f"**LLC error** {c.llc_error * 1e3:.1f} mm · slip {c.foot_slip * 1e3:.1f} mm · "
            f"step {perf['step_mean_ms']:.0f} ms · {perf['fps']:.0f} frames/s\n\n"
            f"**Last event** {last}"
        )
        if text != self._status_text:
            self._status_text = text
            self.status.content = text

    def _follow_run(self, name: str) -> None:
        """Show run ``name`` in the Training panel, reading its metrics from the start."""
        self._run_name, self._run_offset = name, 0
        self._curves, self._last_eval = {}, None

    def _refresh_curves(self) -> None:
        if self._run_name is None:
            active = self.sb.runs.active()
            if active is None:
                return
            self._follow_run(active.name)
        try:
            lines, self._run_offset = self.sb.runs.read_metrics(self._run_name, self._run_offset)
            info = self.sb.runs.get(self._run_name)
        except KeyError:
            return
        episodes = sum(1 for _ in self._curves.get("episode", []))
        for line in lines:
            if line.get("type") == "episode":
                clashed = line.get("clash", line.get("event")) in ("collision", "fall", "unsafe")
                prev = self._curves.get("clashes", [0.0])[-1] if self._curves.get("clashes") else 0.0
                for key, value in (
                    ("episode", line.get("episode", episodes)),
                    ("return", line.get("return")),
                    ("return_paper", line.get("return_paper")),
                    ("targets", line.get("targets_reached")),
                    ("clashes", prev + clashed),
                ):
                    self._curves.setdefault(key, []).append(float(value) if value is not None else math.nan)
                episodes += 1
            elif line.get("type") == "eval":
                self._last_eval = line
            elif line.get("type") == "train":
                losses = {k: v for k, v in line.items() if "loss" in k and isinstance(v, int | float)}
                if losses:
                    self._curves.setdefault("update", []).append(float(len(self._curves.get("update", []))))
                    for key in ("critic_loss", "actor_loss"):
                        self._curves.setdefault(key, []).append(float(losses.get(key, math.nan)))
        self.run_status.content = run_status_text(
            info.name, info.status, episodes, self._last_eval, info.error
        )
        if not lines:
            return
        cv = {k: np.array(v[-CURVE_POINTS:]) for k, v in self._curves.items()}
        if "episode" in cv:
            self.plot_return.data = (cv["episode"], cv["return"], cv["return_paper"])
            self.plot_targets.data = (cv["episode"], cv["targets"], cv["clashes"])
        if "update" in cv:
            self.plot_loss.data = (cv["update"], cv["critic_loss"], cv["actor_loss"])


def run_status_text(
    name: str, status: str, episodes: int, last_eval: dict[str, Any] | None, error: str | None
) -> str:
    """The Training panel's markdown: the run, its state and episodes, its latest validation (runs
    trained with ``eval_every_s``) and the tail of its error."""
    text = f"**{name}**: {status} · {episodes} episodes"
    if last_eval is not None:
        success, clash = last_eval.get("success_rate", math.nan), last_eval.get("clash_rate", math.nan)
        text += (
            f"\n\nvalidation at episode {last_eval.get('train_episodes', '?')}: "
            f"success {success:.2f}, clash {clash:.2f}"
        )
    if error:
        text += f"\n\n```\n{error[-600:]}\n```"
    return text


def _shape_key(item: MapItem) -> tuple[Any, ...]:
    """What a node must be rebuilt for (a move only moves the gizmo)."""
    fields = item_fields(item)
    return tuple(v for k, v in fields.items() if k not in ("x", "y"))

"""Editing the map in the scene: the obstacles and targets as draggable nodes, and the Edit folder.

Click the ground to mark a point, then *Add cylinder / wall / target* places it there (no mark:
ahead of the robot). Click an object to select it: its XY gizmo appears for dragging, and the
folder's fields edit its sizes and yaw. Every edit goes through :class:`Sandbox` -- validated,
saved, applied at the policy's next step; a refused one snaps back and says why.

Objects are numbered by their id, as the API numbers them (and as clash notices name them).
"""

from __future__ import annotations

import math
from typing import Any

import viser
import viser.transforms as vtf

from hexsandbox.app.feedback import notify, safe_call
from hexsandbox.app.loop import MapItem, Snapshot
from hexsandbox.app.sandbox import Sandbox, item_fields
from hexsandbox.core.maps import Cylinder, Target, Wall

LOW_MAX = 0.10  # obstacles up to this height are steppable [m]
LOW_COLOR = (235, 170, 50)
TALL_COLOR = (150, 55, 60)
TARGET_COLOR = (40, 170, 90)


def ground_point(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where a click ray meets the ground z = 0, or None when it points away from it."""
    oz, dz = origin[2], direction[2]
    if abs(dz) < 1e-9 or -oz / dz <= 0:
        return None
    t = -oz / dz
    return origin[0] + t * direction[0], origin[1] + t * direction[1]


def _shape_key(item: MapItem) -> tuple[Any, ...]:
    """What a node must be rebuilt for (a move only moves the gizmo)."""
    return tuple(v for k, v in item_fields(item).items() if k not in ("x", "y"))


class ObjectEditor:
    """The map's objects in the scene and the Edit folder of the panel."""

    def __init__(self, server: viser.ViserServer, sandbox: Sandbox) -> None:
        self.server, self.sb = server, sandbox
        self._nodes: dict[int, tuple[MapItem, viser.TransformControlsHandle]] = {}
        self._map_version = -1
        self._selected: int | None = None
        self._click_xy: tuple[float, float] | None = None
        sc = server.scene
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

    def build_panel(self, gui: viser.GuiApi) -> None:
        """The Edit folder's contents (called inside it)."""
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
        gui.add_button("Clear all").on_click(lambda e: safe_call(e.client, self.sb.clear))

    # --- per frame -------------------------------------------------------------------------

    def update(self, snap: Snapshot) -> None:
        if snap.map_version == self._map_version:
            return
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
            name, scale=0.8, active_axes=(True, True, False), disable_rotations=True,
            disable_axes=not selected, disable_sliders=not selected, depth_test=False,
            position=(item.x, item.y, 0.0),
        )  # fmt: skip
        shapes: list[Any]
        if isinstance(item, Cylinder | Wall):
            color = LOW_COLOR if item.height <= LOW_MAX else TALL_COLOR
            at = (0.0, 0.0, item.height / 2)
            if isinstance(item, Cylinder):
                shapes = [sc.add_cylinder(f"{name}/shape", radius=item.radius, height=item.height,
                                          color=color, position=at)]  # fmt: skip
            else:
                shapes = [sc.add_box(f"{name}/shape", dimensions=(item.length, item.thickness, item.height),
                                     color=color, wxyz=vtf.SO3.from_z_radians(item.yaw).wxyz,
                                     position=at)]  # fmt: skip
        else:
            shapes = [
                sc.add_cylinder(f"{name}/shape", radius=0.5, height=0.01, color=TARGET_COLOR, opacity=0.35,
                                position=(0.0, 0.0, 0.005)),
                sc.add_cylinder(f"{name}/pole", radius=0.03, height=0.5, color=TARGET_COLOR,
                                position=(0, 0, 0.25)),
            ]  # fmt: skip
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
        if self._selected is None or self._selected not in self._nodes:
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

    def _add(self, client: viser.ClientHandle | None, kind: str) -> None:
        fields: dict[str, Any] = {}
        if self._click_xy is not None:
            fields = {"x": round(self._click_xy[0], 3), "y": round(self._click_xy[1], 3)}
        queued = sum(1 for _, item in self.sb.loop.objects() if isinstance(item, Target))
        obj = safe_call(client, self.sb.add_object, kind, fields)
        if obj is None:
            return
        self._click_xy = None
        self.click_mark.visible = False
        self._selected = obj["id"]  # shown as selected once its node exists (next frame)
        self._map_version = -1
        if kind == "target" and queued:
            notify(client, "Target queued",
                   f"target #{obj['id']} comes after the {queued} target(s) before it: the robot walks to "
                   "the current one first", seconds=6.0)  # fmt: skip

    def _moved(
        self, client: viser.ClientHandle | None, obj_id: int, tc: viser.TransformControlsHandle
    ) -> None:
        x, y = (round(float(v), 3) for v in tc.position[:2])
        if safe_call(client, self.sb.update_object, obj_id, {"x": x, "y": y}) is None:
            item = self._nodes[obj_id][0] if obj_id in self._nodes else None
            if item is not None:
                tc.position = (item.x, item.y, 0.0)  # snap back: nothing was changed

    def _field_changed(self, event: viser.GuiEvent, name: str) -> None:
        if event.client is None or self._selected is None:  # our own write, or nothing selected
            return
        value = float(event.target.value)
        change = {name: math.radians(value) if name == "yaw" else value}
        if safe_call(event.client, self.sb.update_object, self._selected, change) is None:
            self._show_selection()  # the fields go back to the object's values

    def _delete(self, client: viser.ClientHandle | None) -> None:
        if self._selected is not None:
            safe_call(client, self.sb.delete_object, self._selected)

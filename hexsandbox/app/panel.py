"""The panel's status line, Playback and Map folders, and the notices everyone watching gets.

The Playback folder also holds the World and Perception menus and, while either is not nominal, what
they drew: the episode's physics parameters and the pose estimate's drift (``sim2real_text``).

Notices go to every page because what they report does not depend on who caused it: a clash
(naming the obstacle by the id the panel and the API use), a policy switch and a map load, whether
they came from this page, another one or a script on the API.
"""

from __future__ import annotations

import json
from typing import Any

import viser

from hexsandbox.app.feedback import notify, notify_all, safe_call
from hexsandbox.app.loop import SPEEDS, Snapshot
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.sim2real import WORLD_CHOICES
from hexsandbox.core.maps import builtin_map, builtin_map_names
from hexsandbox.world.perception import PERCEPTIONS

TRAIL_FOOTHOLDS = 300  # footholds drawn by default (the trail: a third as many body positions)
WORLD_CHECK_S = 1.0  # how often the World menu asks whether MuJoCo imports now (an extra installed live) [s]


def _world_menu(missing: str | None) -> dict[str, Any]:
    """The World menu's options, ``disabled`` and hint when physics cannot be played (``missing``:
    why) or can (None): then the menu says so and stays on kinematic."""
    return {
        "options": WORLD_CHOICES if missing is None else ("kinematic", "physics (not installed)"),
        "disabled": missing is not None,
        "hint": missing or "kinematic: the toy world; physics: MuJoCo, at whatever rate it reaches; "
        "physics-randomized: MuJoCo with each episode's masses, friction, servo gains, force limit, latency "
        "and ground softness drawn (shown below). A switch keeps the map, the policy and the perception and "
        "restarts from the map's start",
    }


PERCEPTION_HINT = ("exact: the policy sees the true height map; noisy: as a body camera placed by a drifting "
                   "pose estimate sees it (depth noise, unseen cells, SLAM drift set back every few steps), "
                   "with a memory of the places seen this episode. "
                   "A switch restarts from the map's start")  # fmt: skip
HEIGHT_VIEWS = ("belief", "truth", "both")  # the height map drawn: the policy's, the true one, or both
HEIGHT_VIEW_HINT = ("belief: the height map the policy sees, unseen cells in magenta; truth: the terrain "
                    "round the true pose; both: the belief's small dots on the truth's large ones (they "
                    "differ only with noisy perception)")  # fmt: skip


def sim2real_text(snap: Snapshot) -> str:
    """The drawn physics of the episode on screen and the perception's noise state, as markdown; empty
    in the nominal world with exact perception."""
    parts = []
    d = snap.physics_draw
    if d is not None:
        legs = d["leg_mass_scale"]
        parts.append(
            f"**Drawn physics** (episode {snap.counters.episode}) body mass ×{d['body_mass_scale']:.2f} · "
            f"leg masses ×{min(legs):.2f}–{max(legs):.2f} · friction {d['friction']:.2f} · servo stiffness "
            f"×{d['stiffness_scale']:.2f} (kp {d['kp']:.2g} N/m) · damping ×{d['damping_scale']:.2f} · force "
            f"limit {d['force_limit_n'] / 1e3:.1f} kN · latency {d['latency_s'] * 1e3:.0f} ms · contact time "
            f"constant {d['contact_timeconst_s'] * 1e3:.1f} ms"
        )
    b = snap.belief
    if b is not None:
        n = b.as_dict()
        x, y, _ = n["pose_error"]
        parts.append(
            f"**Perception** noisy: pose error {x * 1e3:+.0f}, {y * 1e3:+.0f} mm, {n['yaw_error_deg']:+.2f}° "
            f"(drift {n['drift_m'] * 1e3:.0f} mm over {n['steps_since_correction']} of "
            f"{n['correction_steps']} steps to a correction) · {n['unknown_cells']} of {n['cells']} cells "
            "unseen"
        )
    elif snap.perception == "noisy":
        parts.append("**Perception** noisy")
    return "\n\n".join(parts)


def _mm(value: float | None) -> str:
    return "—" if value is None else f"{value * 1e3:.1f} mm"


def status_text(snap: Snapshot, perf: dict[str, float]) -> str:
    """The status markdown at the top of the panel."""
    c = snap.counters
    clashes = " · ".join(f"{k} {v}" for k, v in c.clashes.items())
    last = "—" if c.last_event is None else f"**{c.last_event}** at step {c.last_event_step}"
    if c.last_detail:
        last += f": {c.last_detail}"
    if snap.world != "kinematic":  # what only MuJoCo measures, of the step on screen
        measures = f"**Physics** stance-foot slip {_mm(c.physics_slip)} · " \
                   f"LLC tracking {_mm(c.physics_tracking)}"  # fmt: skip
    else:
        measures = f"**LLC error** {c.llc_error * 1e3:.1f} mm · slip {c.foot_slip * 1e3:.1f} mm"
    return (
        f"**Step** {c.step} · episode {c.episode} ({c.episode_steps} steps) · "
        f"{'playing' if snap.playing else 'paused'} ×{snap.speed:g} · policy `{snap.policy}` · "
        f"world `{snap.world}` · perception `{snap.perception}`\n\n"
        f"**Targets** {c.targets_reached} this episode, {c.targets_total} in all · **Clashes** {clashes}\n\n"
        f"{measures} · step {perf['step_mean_ms']:.0f} ms · scene updates {perf['fps']:.0f}/s (server)\n\n"
        f"**Last event** {last}\n\n"
        f"**Episode {c.episode} began** after step {c.restart_step}: {c.restart}"
    )


class ControlPanel:
    """Status, playback, what is drawn, and maps; the notices of events."""

    def __init__(self, server: viser.ViserServer, sandbox: Sandbox, snap: Snapshot) -> None:
        self.server, self.sb = server, sandbox
        self._status_text = ""
        self._event_step = snap.counters.last_event_step
        self._episode = snap.counters.episode
        self._policy = snap.policy
        self._world = snap.world
        self._perception = snap.perception
        self._sim2real_text = ""
        self._map_loads = snap.map_loads
        self._speed = snap.speed

    def build_status(self, gui: viser.GuiApi) -> None:
        self.status = gui.add_markdown("Starting...")

    def build_playback(self, gui: viser.GuiApi) -> None:
        buttons = gui.add_button_group("Playback", ("Play", "Pause", "Step", "Reset"))
        buttons.on_click(lambda e: safe_call(e.client, self.sb.playback, e.target.value.lower()))
        marks = ((SPEEDS[0], f"{SPEEDS[0]:g}"), (1.0, "1"), (4.0, "4"), (SPEEDS[1], f"{SPEEDS[1]:g}"))
        self.speed = gui.add_slider("Speed", min=SPEEDS[0], max=SPEEDS[1], step=0.1, initial_value=1.0,
                                    marks=marks)  # fmt: skip
        self.speed.on_update(
            lambda e: e.client and safe_call(e.client, self.sb.playback, "speed", self.speed.value)
        )
        self.policy_menu = gui.add_dropdown(
            "Policy", self.sb.policy_names(), initial_value=self.sb.snapshot().policy
        )
        self.policy_menu.on_update(self._policy_changed)
        self._physics_missing = self.sb.worlds()["physics_missing"]  # as GET /api/world says
        menu = _world_menu(self._physics_missing)
        self.world_menu = gui.add_dropdown("World", menu["options"], initial_value=self.sb.snapshot().world,
                                           disabled=menu["disabled"], hint=menu["hint"])  # fmt: skip
        self._worlds_checked = 0.0
        self.world_menu.on_update(self._world_changed)
        self.perception_menu = gui.add_dropdown("Perception", PERCEPTIONS, hint=PERCEPTION_HINT,
                                                initial_value=self.sb.loop.perception)  # fmt: skip
        self.perception_menu.on_update(self._perception_changed)
        self.sim2real = gui.add_markdown("", visible=False)  # the drawn physics, the perception's drift
        self.show_heights = gui.add_checkbox("Show height map", False)
        self.height_view = gui.add_dropdown("Height map shows", HEIGHT_VIEWS, hint=HEIGHT_VIEW_HINT)
        self.show_trail = gui.add_checkbox("Show trail and footholds", True)
        self.trail_footholds = gui.add_slider("Trail [footholds]", min=30, max=3000, step=30,
                                              initial_value=TRAIL_FOOTHOLDS)  # fmt: skip

    def build_maps(self, gui: viser.GuiApi) -> None:
        self.map_name = gui.add_text("Name", "my-map")
        gui.add_button("Save by name").on_click(lambda e: self._save_named(e.client))
        self.map_menu = gui.add_dropdown("Saved / shipped", self._map_choices())
        gui.add_button("Load").on_click(lambda e: self._load_named(e.client))
        upload = gui.add_upload_button("Upload map file", mime_type="application/json")
        upload.on_upload(lambda e: self._upload(e.client, upload.value.content))
        gui.add_button("Download map file").on_click(lambda e: self._download(e.client))

    def refresh_policies(self) -> None:
        self.policy_menu.options = self.sb.policy_names()

    # --- per frame -------------------------------------------------------------------------

    def update(self, snap: Snapshot, refresh: bool) -> None:
        """Notices of what changed since the last frame; the status text when ``refresh``."""
        c = snap.counters
        if c.last_event_step != self._event_step:
            self._event_step = c.last_event_step
            if c.last_event not in (None, "target"):
                body = f"{c.last_detail or c.last_event} (step {c.last_event_step}); " \
                       "the robot starts over."  # fmt: skip
                notify_all(self.server, f"Clash: {c.last_event}", body, color="orange", seconds=5.0)
        if c.episode != self._episode:
            self._episode = c.episode
            if c.restart.startswith("out of steps"):  # a clash has its notice above; this had none
                notify_all(self.server, "Episode", f"{c.restart} after step {c.restart_step}; the robot "
                           "starts over.", seconds=5.0)  # fmt: skip
        if snap.speed != self._speed:  # the slider shows a speed set elsewhere (another page, the API)
            self._speed = self.speed.value = snap.speed
        if snap.policy != self._policy:
            self._policy = snap.policy
            self.policy_menu.value = snap.policy
            notify_all(self.server, "Policy", f"{snap.policy} is in control", seconds=4.0)
        if snap.world != self._world or snap.time - self._worlds_checked >= WORLD_CHECK_S:
            self._worlds_checked = snap.time
            self._show_worlds()  # before the value: the menu must offer the world being played
        if snap.world != self._world:
            self._world = self.world_menu.value = snap.world
            what = {"kinematic": "the toy world", "physics": "MuJoCo, at whatever rate it reaches"}.get(
                snap.world, "MuJoCo with each episode's physics drawn")
            notify_all(self.server, "World", f"{snap.world} ({what}): the same map and policy; the episode "
                       "restarts from the map's start", seconds=5.0)  # fmt: skip
        if snap.perception != self._perception:
            self._perception = self.perception_menu.value = snap.perception
            what = "the true height map" if snap.perception == "exact" else "a camera's view, placed by SLAM"
            notify_all(self.server, "Perception", f"{snap.perception} ({what}): the episode restarts from "
                       "the map's start", seconds=5.0)  # fmt: skip
        if snap.map_loads != self._map_loads:
            self._map_loads = snap.map_loads
            m = snap.map
            notify_all(self.server, "Map loaded", f"{m.name}: {len(m.obstacles)} obstacles, {len(m.targets)} "
                       "targets; the robot starts at the map's start", seconds=5.0)  # fmt: skip
        if refresh:
            text = status_text(snap, self.sb.loop.latency_stats())
            if text != self._status_text:
                self._status_text = text
                self.status.content = text
            extra = sim2real_text(snap)
            if extra != self._sim2real_text:
                self._sim2real_text = extra
                self.sim2real.content, self.sim2real.visible = extra, bool(extra)

    # --- callbacks (viser's thread pool) ---------------------------------------------------------

    def _policy_changed(self, event: viser.GuiEvent) -> None:
        if event.client is not None and self.policy_menu.value != self.sb.snapshot().policy:
            safe_call(event.client, self.sb.set_policy, self.policy_menu.value)

    def _show_worlds(self) -> None:
        """The World menu as ``GET /api/world`` has the worlds now: physics becomes playable once MuJoCo
        imports, with the ``[physics]`` extra installed while the server runs."""
        missing = self.sb.worlds()["physics_missing"]
        if missing != self._physics_missing:
            self._physics_missing = missing
            menu = _world_menu(missing)
            self.world_menu.options = menu["options"]
            self.world_menu.disabled, self.world_menu.hint = menu["disabled"], menu["hint"]

    def _world_changed(self, event: viser.GuiEvent) -> None:
        if event.client is not None and self.world_menu.value != self.sb.snapshot().world:
            safe_call(event.client, self.sb.set_world, self.world_menu.value)
            if self.sb.loop.world != self.world_menu.value:  # refused: the menu shows the world played
                self.world_menu.value = self.sb.loop.world

    def _perception_changed(self, event: viser.GuiEvent) -> None:
        if event.client is not None and self.perception_menu.value != self.sb.loop.perception:
            safe_call(event.client, self.sb.set_perception, self.perception_menu.value)

    def _map_choices(self) -> tuple[str, ...]:
        return tuple(self.sb.store.list_maps()) + tuple(f"shipped:{n}" for n in builtin_map_names())

    def _save_named(self, client: viser.ClientHandle | None) -> None:
        if safe_call(client, self.sb.save_map_as, self.map_name.value) is not None:
            self.map_menu.options = self._map_choices()
            notify(client, "Saved", f"map {self.map_name.value!r}", seconds=3.0)

    def _load_named(self, client: viser.ClientHandle | None) -> None:
        choice = self.map_menu.value
        if choice.startswith("shipped:"):
            safe_call(client, self.sb.load_map, builtin_map(choice.split(":", 1)[1]))
        else:
            safe_call(client, self.sb.load_named_map, choice)

    def _download(self, client: viser.ClientHandle | None) -> None:
        if client is not None:
            client.send_file_download("map.json", self.sb.snapshot().map.to_json().encode())

    def _upload(self, client: viser.ClientHandle | None, content: bytes) -> None:
        try:
            data = json.loads(content.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            notify(client, "Refused", f"not a JSON map file: {e}", color="red", seconds=6.0)
            return
        safe_call(client, self.sb.load_map, data)

"""The panel's Training folder: start and stop runs, train on this map, and follow a run's curves.

The folder follows one run at a time -- the one started from here, else the one going -- reading
its ``metrics.jsonl`` from the start into :class:`RunCurves`. A fine-tune (``tuning.py``) also
shows its policy's success on the map before and after: its first validation ran before the first
step, and the best one is the policy that joins the menu when the run ends.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from hexsandbox.app.curves import CurvePlots, RunCurves, losses_text, run_status_text
from hexsandbox.app.feedback import notify_all, safe_call
from hexsandbox.app.runs import CONFIGS, MAX_MINUTES, REWARDS, RunInfo, RunRequest
from hexsandbox.app.sandbox import Sandbox
from hexsandbox.app.tuning import fine_tune_request, fine_tune_sources
from hexsandbox.learning.config import CONTINUING

MIXES = {"this map only": 1.0, "this map + random maps": 0.5}  # share of the episodes on the map
# What a run from scratch walks on: obstacles per m^2 of its random maps (None: the env's, 0.08). Open
# ground first: there the default preset (the paper's DDPG) reaches targets within a few minutes.
GROUNDS: dict[str, float | None] = {"open ground": 0.0, "random obstacles": None}


def before_after_text(curves: RunCurves) -> str:
    """Success on the map before the fine-tune (its first validation) and after: the validation
    whose policy the run kept as best.pt, or *unchanged* when none beat the first."""
    if not curves.evals:
        return ""
    before = curves.evals[0]
    text = f"**On this map** before: success {before[1]:.2f}, clash {before[2]:.2f}"
    if len(curves.evals) > 1:
        kept = curves.kept or 0
        if kept == 0:
            later = len(curves.evals) - 1
            text += (f" · after: **unchanged**, no later validation of {later} beat it, so the run's "
                     "policy is the one it started from")  # fmt: skip
        else:
            best, at = curves.evals[kept], curves.eval_steps[kept]
            text += (f" · after: success {best[1]:.2f}, clash {best[2]:.2f} (the policy kept, from "
                     f"validation {kept + 1} of {len(curves.evals)}, at env step {at:,})")  # fmt: skip
    return text


class TrainingPanel:
    """Runs from the page; ``on_policies()`` is called when a run's policy joins the menu."""

    def __init__(self, server: viser.ViserServer, sandbox: Sandbox, on_policies: Callable[[], None]) -> None:
        self.server, self.sb = server, sandbox
        self.on_policies = on_policies
        self._run: str | None = None
        self._offset = 0
        self._curves = RunCurves()
        sandbox.run_listeners.append(self._run_ended)

    def build_panel(self, gui: viser.GuiApi) -> None:
        self.minutes = gui.add_slider("Minutes", min=1.0, max=MAX_MINUTES, step=1.0, initial_value=5.0)
        with gui.add_folder("Train on this map"):
            gui.add_markdown(
                "Fine-tune a policy on the map being played, with the recipe that made it; it is "
                "validated on the map before it starts and every 1,024 env steps."
            )
            sources = fine_tune_sources(self.sb) or ["shipped"]
            self.source = gui.add_dropdown("Start from", sources, initial_value=sources[0])
            self.mix = gui.add_dropdown("Maps", tuple(MIXES), initial_value=next(iter(MIXES)))
            gui.add_button("Train on this map").on_click(lambda e: self._fine_tune(e.client))
        with gui.add_folder("From scratch", expand_by_default=False):
            fresh = tuple(c for c in CONFIGS if c not in CONTINUING)  # the others need a policy to start from
            self.config = gui.add_dropdown("Config", fresh, initial_value=RunRequest().config)
            self.reward = gui.add_dropdown("Reward", REWARDS, initial_value="paper")
            self.ground = gui.add_dropdown("Ground", tuple(GROUNDS), initial_value=next(iter(GROUNDS)))
            gui.add_button("Start run").on_click(lambda e: self._start(e.client))
        gui.add_button("Stop run").on_click(lambda e: self._stop(e.client))
        self.status = gui.add_markdown("*No run yet*")
        self.plots = CurvePlots(gui)

    # --- callbacks (viser's thread pool) ---------------------------------------------------------

    def _start(self, client: viser.ClientHandle | None) -> None:
        request = RunRequest(self.config.value, self.reward.value, float(self.minutes.value),
                             density=GROUNDS[self.ground.value])  # fmt: skip
        info = safe_call(client, self.sb.start_run, request)
        if info is not None:
            self.follow(info.name)

    def _fine_tune(self, client: viser.ClientHandle | None) -> None:
        request = safe_call(client, fine_tune_request, self.sb, self.source.value, float(self.minutes.value),
                            MIXES[self.mix.value])  # fmt: skip
        info = request and safe_call(client, self.sb.start_run, request)
        if info:
            self.follow(info.name)

    def _stop(self, client: viser.ClientHandle | None) -> None:
        active = self.sb.runs.active()
        if active is not None:
            safe_call(client, self.sb.runs.stop, active.name)

    def _run_ended(self, info: RunInfo) -> None:
        self.on_policies()
        self.source.options = fine_tune_sources(self.sb) or ["shipped"]
        if info.status == "failed":
            notify_all(self.server, "Training run failed", f"{info.name}: {info.error}", color="red",
                       seconds=15.0)  # fmt: skip
            return
        body = f"{info.name} {info.status}; its policy run:{info.name} is in the Policy menu"
        if self._run == info.name:
            self.refresh()  # the last lines, the final validation among them
            if info.request.train_map is not None:
                body += ". " + before_after_text(self._curves).replace("**", "")
        notify_all(self.server, "Training run ended", body, color="green", seconds=20.0)

    # --- status and curves (the frame thread, a few times a second) -----------------------------

    def follow(self, name: str) -> None:
        """Show run ``name``, reading its metrics from the start."""
        self._run, self._offset, self._curves = name, 0, RunCurves()
        self.plots.show(self._curves)

    def refresh(self) -> None:
        if self._run is None:
            active = self.sb.runs.active()
            if active is None:
                return
            self.follow(active.name)
        assert self._run is not None
        try:
            lines, self._offset = self.sb.runs.read_metrics(self._run, self._offset)
            info = self.sb.runs.get(self._run)
        except KeyError:
            return
        changed = self._curves.add(lines)
        c = self._curves
        text = run_status_text(info.name, info.status, c.episodes, c.last_eval, info.error, losses_text(c))
        if info.request.train_map is not None:
            text += "\n\n" + before_after_text(c)
        if text != self.status.content:
            self.status.content = text
        if changed:
            self.plots.show(self._curves)

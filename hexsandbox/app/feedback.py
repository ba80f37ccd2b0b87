"""What the page tells its users: a refusal to the one who asked, news to everyone watching.

Every panel part calls the sandbox through :func:`safe_call`, so a refused edit, map, policy or run
never raises inside viser's callback pool and always says why, in the words of the error."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from hexsandbox.app.loop import EditError
from hexsandbox.app.runs import RunError
from hexsandbox.app.sandbox import PolicyError
from hexsandbox.app.store import StoreError
from hexsandbox.core.maps import MapError

REFUSALS = (EditError, MapError, StoreError, PolicyError, RunError, KeyError)


def safe_call(client: viser.ClientHandle | None, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``; a refusal becomes a red notification to ``client`` and None is returned."""
    try:
        return fn(*args)
    except REFUSALS as e:
        msg = e.args[0] if isinstance(e, KeyError) else str(e)
        if client is not None:
            client.add_notification("Refused", msg, color="red", auto_close_seconds=6.0)
        return None


def notify(client: viser.ClientHandle | None, title: str, body: str, color: str = "blue",
           seconds: float = 4.0) -> None:  # fmt: skip
    if client is not None:
        client.add_notification(title, body, color=color, auto_close_seconds=seconds)


def notify_all(server: viser.ViserServer, title: str, body: str, color: str = "blue",
               seconds: float = 4.0) -> None:  # fmt: skip
    """A notification to every connected page (news that does not depend on who caused it)."""
    for client in server.get_clients().values():
        client.add_notification(title, body, color=color, auto_close_seconds=seconds)

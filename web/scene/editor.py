"""The shared, stateful graph editor: one current scenario, edit history, save, listeners.

Every client of the 3-D scene edits the same :class:`GraphEditor`; each accepted edit is
announced to the listeners (the scene redraws the graph for every open client, the server
can update its mission and publish an event). A guard supplied by the mission server can
refuse edits that touch tasks already started in a running mission.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path

from coopsar.scenario import Scenario, dump_scenario
from web.scene.edits import EditRefused, EditResult, GraphEdit, apply_edit, safe_scenario_name

log = logging.getLogger(__name__)

EditGuard = Callable[[Scenario, GraphEdit], str | None]
"""Returns a refusal reason for an edit (e.g. its node is being flown), or None to allow."""

EditListener = Callable[[EditResult], None]


class GraphEditor:
    """Applies validated edits to one scenario and saves it.

    Args:
        scenario: the scenario being edited.
        path: the file it came from (``save()`` writes here); ``None`` for an unsaved one.
        guard: optional veto from the mission server.
        history: how many previous scenarios ``undo`` can restore.
    """

    def __init__(
        self,
        scenario: Scenario,
        path: Path | None = None,
        guard: EditGuard | None = None,
        history: int = 50,
    ) -> None:
        self._scenario = scenario
        self.path = path
        self.guard = guard
        self._history: list[Scenario] = []
        self._history_len = history
        self._lock = threading.RLock()
        self._listeners: list[EditListener] = []
        self._replace_listeners: list[Callable[[Scenario], None]] = []
        self.dirty = False

    @property
    def scenario(self) -> Scenario:
        return self._scenario

    def on_edit(self, listener: EditListener) -> None:
        """Call ``listener`` after every accepted edit (and undo)."""
        self._listeners.append(listener)

    def on_replace(self, listener: Callable[[Scenario], None]) -> None:
        """Call ``listener`` with the new scenario after :meth:`replace` (another file loaded)."""
        self._replace_listeners.append(listener)

    def apply(self, edit: GraphEdit) -> EditResult:
        """Validate and apply one edit.

        Raises:
            EditRefused: with the reason, when validation or the guard refuses it.
        """
        with self._lock:
            if self.guard is not None:
                reason = self.guard(self._scenario, edit)
                if reason:
                    raise EditRefused(reason)
            result = apply_edit(self._scenario, edit)
            self._history.append(self._scenario)
            del self._history[: -self._history_len]
            self._scenario = result.scenario
            self.dirty = True
        self._notify(result)
        return result

    def replace(self, scenario: Scenario, path: Path | None = None) -> None:
        """Switch to another scenario (e.g. edited through REST); history is cleared."""
        with self._lock:
            self._scenario = scenario
            if path is not None:
                self.path = path
            self._history.clear()
            self.dirty = False
        for listener in list(self._replace_listeners):
            try:
                listener(scenario)
            except Exception:
                log.exception("scenario replace listener failed")

    def undo(self) -> Scenario:
        """Restore the scenario before the last accepted edit.

        Raises:
            EditRefused: when there is nothing to undo.
        """
        with self._lock:
            if not self._history:
                raise EditRefused("nothing to undo")
            self._scenario = self._history.pop()
            self.dirty = True
            scenario = self._scenario
        self._notify(None)
        return scenario

    def save(self, name: str | None = None) -> Path:
        """Write the scenario to its file, or to ``name`` beside it ("save as").

        Raises:
            EditRefused: without a file to write to, or for an unsafe file name.
        """
        with self._lock:
            if name:
                folder = self.path.parent if self.path is not None else Path.cwd()
                target = folder / safe_scenario_name(name)
            elif self.path is not None:
                target = self.path
            else:
                raise EditRefused("this scenario has no file yet: give a name to save it as")
            try:
                dump_scenario(self._scenario, target)
            except OSError as exc:
                raise EditRefused(f"cannot write {target}: {exc.strerror}") from None
            self.path = target
            self.dirty = False
            return target

    def _notify(self, result: EditResult | None) -> None:
        for listener in list(self._listeners):
            try:
                listener(result)  # type: ignore[arg-type]
            except Exception:
                log.exception("graph edit listener failed")

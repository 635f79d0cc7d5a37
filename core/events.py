"""A minimal event emitter, so core models can announce changes without Qt.

Views connect handlers (``model.events.ranking.connect(self._on_ranking_change)``); the
model emits after it changed. Qt views re-emit on their own thread where needed.
"""

from __future__ import annotations

from typing import Callable

__all__ = ["Event", "EventGroup"]


class Event:
    """One kind of change; handlers are called in connection order."""

    def __init__(self, name: str):
        self.name = name
        self._handlers: list[Callable] = []

    def connect(self, handler: Callable) -> Callable:
        if handler not in self._handlers:
            self._handlers.append(handler)
        return handler

    def disconnect(self, handler: Callable | None = None) -> None:
        if handler is None:
            self._handlers.clear()
        elif handler in self._handlers:
            self._handlers.remove(handler)

    def emit(self, *args, **kwargs) -> None:
        for h in list(self._handlers):
            h(*args, **kwargs)

    def __len__(self) -> int:
        return len(self._handlers)


class EventGroup:
    """Named events of one model: ``EventGroup("a", "b").a.connect(...)``."""

    def __init__(self, *names: str):
        for n in names:
            setattr(self, n, Event(n))
        self._names = names

    def disconnect_all(self) -> None:
        for n in self._names:
            getattr(self, n).disconnect()

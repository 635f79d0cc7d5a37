"""Long work off the UI thread: a QThread that runs one core function and reports back.

The core functions are plain (generators of progress or callbacks, a ``cancel`` poll); this
wrapper turns their callbacks into queued Qt signals, so the window's slots run on the UI
thread. A newer job of the same kind cancels the stale one (napari's histogram worker).
"""

from __future__ import annotations

import threading
import time
import traceback

from PySide6.QtCore import QThread, Signal

from mocapsearch.core.errors import MocapSearchError

__all__ = ["Worker"]


class Worker(QThread):
    """Run ``fn(worker)`` on a thread.

    ``fn`` may call ``worker.report(obj)`` (rate-limited to ~20 Hz unless ``force``) and poll
    ``worker.cancelled()``. Its return value arrives in ``succeeded``; a MocapSearchError's
    message (or an unexpected error's summary) in ``failed``.
    """

    progress = Signal(object)
    succeeded = Signal(object)
    failed = Signal(str)

    def __init__(self, fn, name: str = "", parent=None):
        super().__init__(parent)
        self.fn = fn
        self.name = name
        self._cancel = threading.Event()
        self._last_report = 0.0
        self.setObjectName(f"mocapsearch-{name or 'worker'}")

    def cancel(self) -> None:
        self._cancel.set()

    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def report(self, obj, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_report > 0.05:
            self._last_report = now
            self.progress.emit(obj)

    def run(self) -> None:  # noqa: D401 - QThread entry point
        try:
            result = self.fn(self)
        except MocapSearchError as exc:
            self.failed.emit(str(exc))
        except MemoryError:
            self.failed.emit("out of memory")
        except Exception as exc:  # noqa: BLE001 - a bug must not kill the window silently
            traceback.print_exc()
            self.failed.emit(f"unexpected error: {type(exc).__name__}: {exc}")
        else:
            self.succeeded.emit(result)

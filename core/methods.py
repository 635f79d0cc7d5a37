"""The similarity methods a user can choose, and their default controls."""

from __future__ import annotations

from .errors import MocapSearchError

__all__ = ["METHODS", "DEFAULT_METHOD", "check_method", "default_controls", "method_title", "method_name"]

#: ``paper``: the reference method of METHOD.md; ``enhanced``: :mod:`.enhanced`.
METHODS = ("enhanced", "paper")
DEFAULT_METHOD = "enhanced"

_TITLES = {
    "paper": "Paper (Takebayashi et al.): where the effectors go",
    "enhanced": "Enhanced: how they move, in a metric learned across styles",
}


_NAMES = {"paper": "Paper (Takebayashi et al.)", "enhanced": "Enhanced"}


def check_method(method: str) -> str:
    if method not in METHODS:
        raise MocapSearchError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    return method


def method_title(method: str) -> str:
    return _TITLES[check_method(method)]


def method_name(method: str) -> str:
    """The method's short name, as a menu or a header shows it."""
    return _NAMES[check_method(method)]


def default_controls(method: str) -> tuple[float, int]:
    """(t, L) a method starts with: the paper's experiment's, or the fitted ones."""
    if check_method(method) == "paper":
        from .similarity import DEFAULT_LEVEL, DEFAULT_T

        return DEFAULT_T, DEFAULT_LEVEL
    from .enhanced import default_params

    p = default_params()
    return p.t, p.level

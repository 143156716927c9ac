"""Ctrl-C that is never lost. Python raises KeyboardInterrupt wherever the main thread is when it
handles the signal, also inside a garbage-collection callback (JAX registers one), where the
exception is printed as "ignored" and dropped: the run would go on to its end. The command lines
install ``catch``: SIGINT is noted as well as raised, and ``check`` (at every decision boundary of
a batch, and when a command's work is done) raises again once it was noted. A noted Ctrl-C that
Python drops is not printed either (the "Exception ignored" traceback): the user sees the one line
the command prints when it stops."""

from __future__ import annotations

import signal
import sys
import threading

_noted = False


def _on_sigint(signum, frame):
    global _noted
    _noted = True
    raise KeyboardInterrupt


def _quiet_when_noted(previous):
    def hook(unraisable):
        if not (_noted and isinstance(unraisable.exc_value, KeyboardInterrupt)):
            previous(unraisable)
    hook.previous = previous
    return hook


def catch() -> None:
    """Note every SIGINT of this process (from the main thread; elsewhere a no-op)."""
    global _noted
    _noted = False
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)
        if not hasattr(sys.unraisablehook, "previous"):
            sys.unraisablehook = _quiet_when_noted(sys.unraisablehook)


def check() -> None:
    """Raise KeyboardInterrupt if a SIGINT was noted (one that was raised where it was dropped)."""
    if _noted:
        raise KeyboardInterrupt

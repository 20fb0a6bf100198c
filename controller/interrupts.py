"""Ctrl-C that a native library cannot swallow.

Python turns SIGINT into a KeyboardInterrupt at the next bytecode, or inside a C call that
checks for signals. A native library that checks for signals and then clears the error it got
loses the KeyboardInterrupt. C++ bindings clear errors as they try one overload after another;
that is the likely path, but it is not proven. Twice a tune_dither.py run interrupted as its
batch started went on running for minutes, with the Ctrl-C lost (tests/test_interrupts.py;
2 runs in about 10 CI runs).

:func:`install` sets a SIGINT handler that raises KeyboardInterrupt as before, and also
records the request. The control loop checks the record every period (:func:`check`), so a
swallowed Ctrl-C stops the run one period later.
"""

from __future__ import annotations

import signal

_requested = False


def _handler(signum, frame) -> None:
    global _requested
    _requested = True
    raise KeyboardInterrupt


def install() -> None:
    """From here on, Ctrl-C raises KeyboardInterrupt and is also recorded (main thread only).
    The record lasts until a run's abort handles it, or :func:`clear`: a program that catches
    a KeyboardInterrupt and goes on to another run calls clear() first."""
    global _requested
    _requested = False
    signal.signal(signal.SIGINT, _handler)


def check() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C was recorded that nothing has raised through yet.
    Called by the control loop every period."""
    global _requested
    if _requested:
        _requested = False
        raise KeyboardInterrupt


def clear() -> None:
    """Forget a recorded Ctrl-C: the KeyboardInterrupt it raised was handled."""
    global _requested
    _requested = False

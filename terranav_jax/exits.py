"""Leaving a command at once: no interpreter shutdown, no waiting on threads."""

from __future__ import annotations

import os
import sys


def exit_now(code: int, caller: str) -> int:
    """Ends the process with `code` when `caller` (the calling module's `__name__`) is
    "__main__"; called in-process (tests), returns `code` as usual.

    For two ways out that the interpreter's own shutdown would spoil:
    - a second Ctrl-C (abort without saving): the interpreter would join the training threads,
      and so wait for their current chunk (minutes) before exiting;
    - a failed save: orbax's background threads keep posting to a closed event loop and would
      bury the one-line reason under tracebacks.
    Every file a run reads back was written atomically before we get here, so nothing is left
    half-written."""
    sys.stdout.flush()
    sys.stderr.flush()
    if caller == "__main__":
        os._exit(code)
    return code

"""The loop of the command's open3d child (:mod:`krot_colmap.open3d_process`).

Apart from open3d and numpy (through :mod:`krot_colmap.compare`), it imports
only what its pipes need: the child races the command to finish importing
open3d before the command's solve starts on both cores.
"""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys

_PROTOCOL = pickle.HIGHEST_PROTOCOL


def serve(reply_fd: int) -> None:
    """Import open3d, then answer each pickled ``(func, args)`` on stdin until it closes.

    Each answer, on ``reply_fd``, is ``("ok", result)``, ``("raised", exception)``
    or ``("unsent", None)`` when those do not pickle.  Any other failure ends the
    child silently: the command then runs the call itself.
    """
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the command's; it stops the child
        gc.disable()  # the import's many objects would trigger collections that find nothing
        from .compare import _open3d

        _open3d()
        gc.set_threshold(10_000, 10, 10)  # as in the command (krot_colmap.cli.entrypoint)
        gc.enable()
        requests = sys.stdin.buffer
        with os.fdopen(reply_fd, "wb") as replies:
            while True:
                try:
                    func, args = pickle.load(requests)
                except EOFError:
                    return
                try:
                    reply = ("ok", func(*args))
                except Exception as exc:
                    reply = ("raised", exc)
                try:
                    data = pickle.dumps(reply, protocol=_PROTOCOL)
                except Exception:
                    data = pickle.dumps(("unsent", None), protocol=_PROTOCOL)
                replies.write(data)
                replies.flush()
    except BaseException:  # no traceback on the command's terminal
        os._exit(1)

"""open3d in a child process that imports it while the command reads and solves.

``import open3d`` takes 0.35-0.4 s of a warm ``krot-colmap solve`` on a small
model, and the command needs open3d only at the end, to compare the solution
with the input.  Until its solve starts, the command runs on one core (the
imports of numba and pycolmap, reading the model, loading the compiled
kernels).  :func:`prefetched` starts a second interpreter that imports open3d
on the other core meanwhile; :func:`run` then sends the comparison there (its
arguments and result pickled through pipes) and waits for the answer.

The answer is the one this process would compute: the same function on the
same arrays.  What the function raises is raised here; what the child would
print goes nowhere (the command's output stays its own).  If the child cannot
start, exits, or cannot send its result, the call runs in this process instead.
Only the command (:func:`krot_colmap.cli.entrypoint`) starts one; elsewhere
:func:`run` calls the function directly.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from ._open3d_child import _PROTOCOL

logger = logging.getLogger("krot_colmap")

R = TypeVar("R")

# the child reads the parent's sys.path first, so that it imports the same krot_colmap
_BOOT = (
    "import pickle, sys\n"
    "sys.path[:] = pickle.load(sys.stdin.buffer)\n"
    "from krot_colmap._open3d_child import serve\n"
    "serve(int(sys.argv[1]))\n"
)


class Open3DProcess:
    """A child interpreter that imports open3d, then runs the calls it is sent.

    Use :meth:`start`, which returns None where no child can be started.
    """

    def __init__(self, proc: subprocess.Popen, replies) -> None:
        self._proc: subprocess.Popen | None = proc
        self._replies = replies

    @classmethod
    def start(cls) -> Open3DProcess | None:
        """Launch the child (it imports open3d at once); None if that fails or is unsupported."""
        if os.name != "posix" or not sys.executable:  # pass_fds; an embedded interpreter
            return None
        read_fd, write_fd = os.pipe()
        proc = None
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", _BOOT, str(write_fd)],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                pass_fds=(write_fd,),
            )  # fmt: skip
            pickle.dump(list(sys.path), proc.stdin, protocol=_PROTOCOL)
            proc.stdin.flush()
        except Exception as exc:  # no interpreter to start, a full process table, ...
            logger.debug("open3d child not started: %s", exc)
            if proc is not None:  # it started but does not take its first message
                proc.kill()
                proc.wait()
                with contextlib.suppress(OSError):
                    proc.stdin.close()
            os.close(read_fd)
            return None
        finally:
            os.close(write_fd)
        return cls(proc, os.fdopen(read_fd, "rb"))

    @property
    def alive(self) -> bool:
        return self._proc is not None

    def call(self, func: Callable[..., R], *args: Any) -> R:
        """``func(*args)`` in the child; in this process if the child is gone.

        ``func`` must be a module-level function (it is pickled by name).
        """
        proc = self._proc
        if proc is None:
            return func(*args)
        try:
            pickle.dump((func, args), proc.stdin, protocol=_PROTOCOL)
            proc.stdin.flush()
            kind, value = pickle.load(self._replies)
        except Exception as exc:  # a broken pipe, a child that exited, a reply that did not load
            logger.debug("open3d child failed (%s: %s); running %s here", type(exc).__name__, exc, func.__name__)
            self.close()
            return func(*args)
        if kind == "ok":
            return value
        if kind == "raised":
            raise value
        logger.debug("open3d child could not send the result of %s; running it here", func.__name__)
        self.close()
        return func(*args)

    def close(self) -> None:
        """Stop the child (it holds nothing to save) and release the pipes."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        proc.kill()
        proc.wait()
        with contextlib.suppress(OSError):
            proc.stdin.close()
        self._replies.close()


_ACTIVE: Open3DProcess | None = None


@contextlib.contextmanager
def prefetched(enabled: bool = True) -> Iterator[Open3DProcess | None]:
    """Within the block, :func:`run` sends its calls to a child that imports open3d now."""
    global _ACTIVE
    child = Open3DProcess.start() if enabled and _ACTIVE is None else None
    if child is not None:
        _ACTIVE = child
    try:
        yield child
    finally:
        if child is not None:
            _ACTIVE = None
            child.close()


def run(func: Callable[..., R], *args: Any) -> R:
    """``func(*args)``: in the child of :func:`prefetched` where one runs, else here."""
    child = _ACTIVE
    return func(*args) if child is None else child.call(func, *args)

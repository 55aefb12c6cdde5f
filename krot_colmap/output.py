"""Safe output folders: checks, a temporary folder beside the target, rename."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class OutputError(ValueError):
    """The output folder cannot be used (one-line message)."""


def _is_relative_to(a: Path, b: Path) -> bool:
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def check_output(input_dir: Path, output_dir: Path, overwrite: bool) -> None:
    """Refuse an output that is, contains or lies inside the input, or is occupied."""
    src = input_dir.resolve()
    dst = output_dir.resolve()
    if dst == src:
        raise OutputError(f"{output_dir}: the output folder is the input model")
    if _is_relative_to(dst, src):
        raise OutputError(f"{output_dir}: the output folder lies inside the input model")
    if _is_relative_to(src, dst):
        raise OutputError(f"{output_dir}: the output folder contains the input model")
    if dst.exists() and not dst.is_dir():
        raise OutputError(f"{output_dir}: exists and is not a folder")
    if dst.is_dir() and any(dst.iterdir()) and not overwrite:
        raise OutputError(f"{output_dir}: not empty (use --overwrite to replace it)")
    parent = dst.parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{output_dir}: cannot create the parent folder ({exc.strerror})") from None
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{output_dir}: the parent folder is not writable")


@contextmanager
def atomic_folder(output_dir: Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``output_dir``; rename it into place on success.

    On any exception (``KeyboardInterrupt`` included) the temporary folder is
    removed and ``output_dir`` is left as it was.
    """
    dst = output_dir.resolve()
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.tmp-", dir=dst.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)
        if dst.exists():
            backup = Path(tempfile.mkdtemp(prefix=f".{dst.name}.old-", dir=dst.parent))
            os.rmdir(backup)
            os.rename(dst, backup)
            try:
                os.rename(tmp, dst)
            except BaseException:
                os.rename(backup, dst)
                raise
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.rename(tmp, dst)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)

"""Output files and directories that are either whole or absent.

A run stages its files in a hidden sibling directory and moves them into ``--out DIR`` only
when every file is written, so an interrupted or failed run never leaves a directory that
looks complete.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from maps.errors import BadInputError
from maps.io import usual_file_mode


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Validate an output directory path before any work is done.

    Raises :class:`BadInputError` when ``path`` is empty or an existing file, or when it (if
    it exists) or its nearest existing ancestor cannot be written in (the run stages its files
    beside it, then moves them in).
    """
    if not str(path).strip():
        raise BadInputError(flag, "is empty; pass a directory path")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise BadInputError(flag, f"{out} is a file, not a directory; pass a directory path")
    if out.is_dir():
        _probe_writable(out, flag)
    parent = out.resolve().parent
    for anc in [parent, *parent.parents]:
        if anc.exists():
            if not anc.is_dir():
                raise BadInputError(flag, f"{anc} is a file, so {out} cannot be created")
            _probe_writable(anc, flag)
            break
    return out


def _probe_writable(directory: Path, flag: str) -> None:
    """Create and remove a directory in ``directory``: the only sure test that a run can
    write there (``os.access`` says yes for root on read-only mounts and on /proc)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".quadnav-probe-", dir=directory))
    except OSError as exc:
        raise BadInputError(flag, f"cannot write in {directory}: {exc.strerror or exc}") from None


@contextlib.contextmanager
def staged_output_dir(
    path: str | os.PathLike, flag: str = "--out", optional: Sequence[str] = ()
) -> Iterator[Path]:
    """Yield a staging directory whose files land in ``path`` only if the block succeeds.

    Files already in ``path`` with the same names are replaced, and the ``optional`` outputs
    of such a run (files or directories) that this one did not write are removed, so that
    ``path`` holds one run (a ``bag/`` of an earlier run stood beside a later run's files);
    other files there are left alone. On an exception the staging directory is removed and
    ``path`` is unchanged.
    """
    out = check_output_dir(path, flag)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield stage
        out.mkdir(parents=True, exist_ok=True)
        for name in optional:
            stale = out / name
            if not (stage / name).exists() and (stale.exists() or stale.is_symlink()):
                _remove(stale)
        for item in sorted(stage.iterdir()):
            dest = out / item.name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)
            os.replace(item, dest)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _remove(path: Path) -> None:
    """Delete a file, a symlink or a directory tree."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def check_output_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Validate an output file path: not a directory, parent creatable."""
    out = Path(path)
    if out.is_dir():
        raise BadInputError(flag, f"{out} is a directory; pass a file path")
    check_output_dir(out.parent if str(out.parent) else ".", flag)
    return out


@contextlib.contextmanager
def staged_output_file(path: str | os.PathLike, flag: str = "--out") -> Iterator[Path]:
    """Yield a temporary file path that is renamed to ``path`` only if the block succeeds."""
    out = check_output_file(path, flag)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.partial-", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, usual_file_mode())  # mkstemp creates 0600 files
        os.replace(tmp, out)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)

"""Output folders that appear whole or not at all, and never replace what they should not.

Every command that writes a folder (``encircle run``, ``swarm``, ``locate``) checks it first with
:func:`check_output_dir` and fills it through :func:`staged_dir`: a hidden sibling folder is written and
renamed into place at the end, so a failed run leaves nothing behind. Because the output folder is
replaced as a whole, an existing ``--out`` is only replaced when it is empty or an earlier output of
encircle (it holds the :data:`MARKER` file, or ``metrics.json`` / ``detections.csv`` from before the
marker existed), and never when it is, or contains, the working folder or one of the run's inputs.

One run per output folder: :func:`output_lock` takes an exclusive ``flock`` on ``.NAME.lock`` beside
``OUT`` (re-entrant within a process) and refuses a second run into the same folder at once
(:class:`OutputBusyError`); the kernel drops the lock however its holder dies. Every hidden working folder
of a run (:func:`scratch_dir`, :func:`staged_dir`) holds a :data:`SCRATCH` file naming its output
folder, so the next run that takes the lock of that folder knows the folder's owner is gone and removes
it (a run killed with SIGKILL cannot clean up after itself); folders of other outputs whose lock is
free go too, those of a live run are left alone.
"""

from __future__ import annotations

import atexit
import errno
import fcntl
import json
import logging
import os
import shutil
import tempfile
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

#: file that marks a folder as written by encircle (so a later run may replace it)
MARKER = ".encircle-output"
#: file in a run's hidden working folder: the output folder it belongs to and the run's pid
SCRATCH = ".encircle-scratch"
_EARLIER = ("metrics.json", "detections.csv")
log = logging.getLogger(__name__)


class OutputDirError(ValueError):
    """An output folder that cannot or must not be written; the message names it and says why."""


class OutputBusyError(OutputDirError):
    """Another run is writing the output folder now (it holds the folder's lock)."""


def lock_path(out_dir: str | Path) -> Path:
    """The lock file of an output folder: ``.NAME.lock`` beside it."""
    out = Path(os.path.abspath(out_dir))
    return out.parent / f".{out.name}.lock"


class _Lock:
    def __init__(self, path: Path, fd: int):
        self.path, self.fd, self.count = path, fd, 1


_HELD: dict[str, _Lock] = {}
_HELD_GUARD = threading.Lock()


def _try_lock(path: Path) -> int | None:
    """An fd holding the exclusive flock of ``path`` (created if missing), or None while another holds it.
    A lock file unlinked by its last holder between our open and our flock is opened again."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return None
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # we locked a file its holder had just removed: take the new one


def _unlock(path: Path, fd: int) -> None:
    try:
        path.unlink()  # while still holding the lock (see _try_lock)
    except FileNotFoundError:
        pass
    os.close(fd)


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


def acquire_output(out_dir: str | Path) -> Path:
    """Take the lock of ``out_dir`` (re-entrant in this process; :func:`release_output` gives it back) and
    remove the hidden working folders of runs into it that were killed; raises :class:`OutputBusyError`
    while another process holds it."""
    path = lock_path(out_dir)
    key = str(path)
    with _HELD_GUARD:
        held = _HELD.get(key)
        if held is not None:
            held.count += 1
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = _try_lock(path)
        if fd is None:
            raise OutputBusyError(
                f"--out {out_dir}: another encircle run{_holder(path)} is writing this folder now (it holds "
                f"{path.name}); wait for it to finish or pick another --out"
            )
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _HELD[key] = _Lock(path, fd)
    sweep_stale(path.parent)
    return path


def release_output(out_dir: str | Path) -> None:
    """Give back one :func:`acquire_output` of ``out_dir``; the last one removes the lock file."""
    key = str(lock_path(out_dir))
    with _HELD_GUARD:
        held = _HELD.get(key)
        if held is None:
            return
        held.count -= 1
        if held.count <= 0:
            del _HELD[key]
            _unlock(held.path, held.fd)


@atexit.register
def _release_all() -> None:  # a process that exits normally removes its lock files
    with _HELD_GUARD:
        for key in list(_HELD):
            held = _HELD.pop(key)
            _unlock(held.path, held.fd)


@contextmanager
def output_lock(out_dir: str | Path) -> Iterator[Path]:
    """:func:`acquire_output` for the ``with`` block; yields the lock file's path."""
    p = acquire_output(out_dir)
    try:
        yield p
    finally:
        release_output(out_dir)


def scratch_dir(out_dir: str | Path, tag: str) -> Path:
    """A new hidden working folder ``.NAME.TAG-XXXXXXXX`` beside ``out_dir``, marked (:data:`SCRATCH`) so
    that the next run removes it should this one be killed. Hold :func:`output_lock` of ``out_dir``
    while it exists."""
    out = Path(os.path.abspath(out_dir))
    out.parent.mkdir(parents=True, exist_ok=True)
    d = Path(tempfile.mkdtemp(prefix=f".{out.name}.{tag}-", dir=out.parent))
    (d / SCRATCH).write_text(json.dumps({"out": out.name, "pid": os.getpid()}) + "\n")
    return d


def sweep_stale(folder: str | Path) -> list[Path]:
    """Remove the hidden working folders in ``folder`` whose run is gone (module docstring); returns them.
    Each removal is logged (a warning: printed on stderr unless logging is configured otherwise)."""
    removed: list[Path] = []
    try:
        listing = [e for e in Path(folder).iterdir() if e.name.startswith(".") and not e.is_symlink()]
    except OSError:
        return removed
    entries = [e for e in listing if e.is_dir()]
    for lf in listing:
        if lf.name.endswith(".lock") and lf.is_file() and _stale_lock(lf):
            removed.append(lf)
    for d in entries:
        try:
            owner = json.loads((d / SCRATCH).read_text())["out"]
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not a working folder of ours
        if not isinstance(owner, str) or "/" in owner or not d.name.startswith(f".{owner}."):
            continue
        lp = Path(folder) / f".{owner}.lock"
        with _HELD_GUARD:
            mine = str(Path(os.path.abspath(lp))) in _HELD
        fd = None
        if not mine:
            fd = _try_lock(lp)
            if fd is None:
                continue  # a live run's folder
        try:
            if mine and _owned_here(d):
                continue  # this process's own working folder
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
            log.warning("removed %s: the working folder of an encircle run into %s that was killed", d, owner)
        finally:
            if fd is not None:
                _unlock(lp, fd)
    return removed


def _stale_lock(path: Path) -> bool:
    """Remove ``path`` when it is a lock file of ours (``PID`` and a newline) that nobody holds and whose
    process is gone (a run killed with SIGKILL before it could remove it); True when removed."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError):
        return False
    if not (text.endswith("\n") and text[:-1].isdigit()):
        return False
    try:
        os.kill(int(text[:-1]), 0)
        return False  # its process lives (it may be about to take the lock again)
    except ProcessLookupError:
        pass
    except PermissionError:
        return False
    with _HELD_GUARD:
        if str(Path(os.path.abspath(path))) in _HELD:
            return False
    fd = _try_lock(path)
    if fd is None:
        return False
    _unlock(path, fd)
    log.warning("removed %s: the lock file of an encircle run that was killed", path)
    return True


def _owned_here(d: Path) -> bool:
    try:
        return json.loads((d / SCRATCH).read_text()).get("pid") == os.getpid()
    except (OSError, ValueError, AttributeError):
        return False


def _is_earlier_output(folder: Path) -> bool:
    return (folder / MARKER).is_file() or any((folder / f).is_file() for f in _EARLIER)


def check_output_dir(out_dir: str | Path, inputs: Iterable[str | Path] = ()) -> list[Path]:
    """Raise :class:`OutputDirError` unless ``out_dir`` can be written and replaced safely (see the module
    docstring); returns its missing parent folders, outermost first (staging creates them; a caller
    removes them again if the run fails)."""
    out_dir = Path(out_dir)
    here = out_dir.resolve()
    for p in [*inputs, Path.cwd()]:
        rp = Path(p).resolve()
        if here == rp or here in rp.parents:
            raise OutputDirError(
                f"--out {out_dir}: holds {p} (an input or the working folder); the output folder is "
                "replaced as a whole, so pick another"
            )
    if out_dir.exists() or out_dir.is_symlink():
        if not out_dir.is_dir():
            raise OutputDirError(f"--out {out_dir}: exists and is not a folder; --out names the output folder")
        try:
            entries = list(out_dir.iterdir())
        except OSError as exc:
            raise OutputDirError(f"--out {out_dir}: cannot read the existing folder: {exc.strerror or exc}") from None
        if entries and not _is_earlier_output(out_dir):
            raise OutputDirError(
                f"--out {out_dir}: exists and is not an earlier encircle output; the output folder is "
                "replaced as a whole, so pick another or remove it"
            )
    missing = []
    p = Path(os.path.abspath(out_dir)).parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    if not p.is_dir():
        raise OutputDirError(f"--out {out_dir}: cannot create the output folder ({p} is not a folder)")
    if not os.access(p, os.W_OK | os.X_OK):
        raise OutputDirError(f"--out {out_dir}: {p} is not writable")
    return missing[::-1]


@contextmanager
def staged_dir(out_dir: str | Path) -> Iterator[Path]:
    """Yield a hidden sibling folder of ``out_dir`` to fill; on success it replaces ``out_dir`` (an earlier
    output is removed; anything else is refused, see :func:`check_output_dir`), on any error it is
    removed and ``out_dir`` is left as it was. Holds :func:`output_lock` of ``out_dir`` meanwhile."""
    out_dir = Path(out_dir)
    ours = _is_earlier_output(out_dir) or (out_dir / SCRATCH).is_file()  # an earlier output, or a run's working folder
    if out_dir.exists() and any(out_dir.iterdir()) and not ours:
        raise OutputDirError(f"{out_dir}: exists and is not an earlier encircle output; not replaced")
    with output_lock(out_dir):
        tmp = scratch_dir(out_dir, "out")
        try:
            yield tmp
            (tmp / SCRATCH).unlink(missing_ok=True)
            (tmp / MARKER).write_text("written by encircle; the next run into this folder replaces it\n")
            if out_dir.exists():
                shutil.rmtree(out_dir)
            tmp.rename(out_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

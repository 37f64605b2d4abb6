"""Atomic file output: write to a temporary file beside the target, then rename,
so nothing is ever left half-written."""

from __future__ import annotations

import glob
import os
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager, suppress
from pathlib import Path

from agiletrack.core.errors import AgiletrackError, ConfigError

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None


@contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path in the target's directory; rename it onto ``path``
    if the block succeeds, delete it otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix,
                               dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


class RunLockedError(AgiletrackError):
    """Another run holds the output folder's lock (one line naming its process)."""


def _lock_holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 512).decode("utf-8", "replace").strip()
    return text or "a process that has not written its name yet"


@contextmanager
def run_lock(target):
    """Hold ``target``'s run lock for the block: a lock file ``.<name>.lock`` beside
    ``target`` (so that ``target`` itself can be replaced whole), locked with
    ``flock`` and naming the holding process.  A second run on the same ``target``
    raises :class:`RunLockedError` at once; a lock left by a killed process is free
    (the kernel drops ``flock`` locks with their process).  The file is removed on
    release."""
    target = Path(target).resolve()  # one lock however the folder is spelled
    target.parent.mkdir(parents=True, exist_ok=True)
    lock = target.parent / f".{target.name}.lock"
    if fcntl is None:  # no flock (Windows): a lock file created exclusively
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise RunLockedError(f"{target}: in use by another run ({lock.read_text().strip()}; "
                                 f"remove {lock} if that process is gone)") from None
    else:
        while True:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = _lock_holder(fd)
                os.close(fd)
                raise RunLockedError(f"{target}: in use by another run ({holder})") from None
            # its last holder may have removed the file between our open and flock
            try:
                if os.path.samestat(os.fstat(fd), os.stat(lock)):
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
    os.ftruncate(fd, 0)
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    os.write(fd, f"process {os.getpid()} on {socket.gethostname()}, since {started}".encode())
    try:
        yield
    finally:
        if fcntl is None:  # Windows cannot remove a file that is still open
            os.close(fd)
        with suppress(FileNotFoundError):
            os.unlink(lock)
        if fcntl is not None:  # removed while still locked: no one can lock the old file
            os.close(fd)


@contextmanager
def report_folder(target, names, keep=()):
    """Write a report folder as one run or none: hold ``target``'s :func:`run_lock` for
    the block, yield a fresh temporary folder beside ``target`` to write into, and on
    success swap it in whole; on any failure (a kill included) ``target`` keeps what it
    held.  An existing ``target`` is replaced only if it holds nothing but files named
    in ``names`` (what this kind of report writes): :class:`ConfigError` otherwise,
    before any work starts, so that ``--out .`` can never replace a user's folder.
    ``keep``: sub-folders the run writes into ``target`` itself as it goes (finished
    shards, :mod:`agiletrack.experiments.cluster`): allowed there, and carried into the
    new report when it is swapped in."""
    target = Path(target).resolve()
    names = frozenset(names)
    keep = frozenset(keep)
    cwd = Path.cwd().resolve()
    if cwd == target or target in cwd.parents:
        raise ConfigError(f"{target}: is the working folder or holds it; a report folder is "
                          f"replaced whole, so name a folder inside it (e.g. {target / 'report'})")
    if os.path.ismount(target):
        raise ConfigError(f"{target}: is a mount point, which cannot be replaced whole; name a "
                          f"folder inside it (e.g. {target / 'report'})")
    with run_lock(target):
        if target.exists() and not target.is_dir():
            raise ConfigError(f"{target}: exists and is not a folder")
        stem = glob.escape(f".{target.name}")
        if not target.exists():  # a run killed between its two renames: its old report back
            for old in sorted(target.parent.glob(f"{stem}.old-*")):
                if (old / target.name).is_dir():
                    os.replace(old / target.name, target)
                    break
        for orphan in [*target.parent.glob(f"{stem}.tmp-*"),
                       *target.parent.glob(f"{stem}.old-*")]:
            shutil.rmtree(orphan, ignore_errors=True)  # a killed run's (we hold the lock)
        if target.is_dir():
            for p in sorted(target.iterdir()):
                if p.name in keep and p.is_dir() and not p.is_symlink():
                    continue
                if p.name not in names or p.is_symlink() or not p.is_file():
                    raise ConfigError(
                        f"{target}: holds {p.name!r}, which this report does not write "
                        f"({', '.join(sorted(names))}); the folder is replaced whole, so "
                        f"choose a new or empty one")
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        umask = os.umask(0)
        os.umask(umask)
        try:
            yield tmp
            os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; give the usual mode
            for name in sorted(keep):
                if (target / name).is_dir() and not (tmp / name).exists():
                    os.replace(target / name, tmp / name)
            if target.is_dir():
                old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
                os.replace(target, old / target.name)
                os.replace(tmp, target)
                shutil.rmtree(old)
            else:
                os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

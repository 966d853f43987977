"""Durable, atomic file output: write beside the target, fsync, then rename.

A reader never sees half a file, and an existing file survives a failed or killed write.

- The temporary file is named ``.NAME.<host>-<pid>.<token>.tmp`` beside ``NAME`` and created with mode
  ``0o666`` filtered by the process umask (what a plain :func:`open` gives: 0644 under umask 022),
  not :func:`tempfile.mkstemp`'s 0600; replacing an existing file keeps that file's mode, as writing
  it in place would.
- The file is flushed to disk (``fsync``) before the rename, and its folder after it, so that a
  power cut leaves either the old or the new file.
- Temporaries of writers that died (killed, out of memory) are recognised by the name pattern and a
  dead ``<pid>``, and removed by the next write of the same target (:func:`clean_stale`).
- :func:`copy_bytes` starts a temporary from the target's bytes (a reflink where the file system can), for
  writes that add to a file with a library that writes in place (HDF5): the target itself is never opened
  for writing.
- :func:`locked` serialises the writers of one file with an advisory ``fcntl.flock`` on
  ``.NAME.lock`` beside it (read-modify-write appends hold it from the read to the rename).  The lock
  file stays in place: removing it would let two writers lock two different files.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import re
import secrets
import shutil
import socket
import threading
import time
from pathlib import Path

from ..exceptions import ArchiveError

#: seconds a writer waits for the lock of a file before giving up (:class:`ArchiveError`)
LOCK_TIMEOUT = 120.0
#: the environment variable that sets the lock timeout [s] of this process (read at each write)
LOCK_TIMEOUT_ENV = "TRIAXDS_LOCK_TIMEOUT"


def lock_timeout() -> float:
    """The lock timeout [s]: ``$TRIAXDS_LOCK_TIMEOUT`` when set, else :data:`LOCK_TIMEOUT`.  A value that is
    no finite number >= 0 (``abc``, ``nan``, empty) is an :class:`~triaxds.exceptions.ArchiveError` naming
    the variable, at the write that needs it, never a traceback at import."""
    raw = os.environ.get(LOCK_TIMEOUT_ENV)
    if raw is None:
        return LOCK_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value >= 0):
        raise ArchiveError(f"${LOCK_TIMEOUT_ENV} = {raw!r}: the lock timeout must be a number of seconds >= 0")
    return value


_POLL = 0.05
_held = threading.local()


def _host() -> str:
    # in the name so that a cleaner on another machine sharing the folder never judges our pid
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:32] or "host"


def _temp_name(path: Path) -> str:
    return f".{path.name}.{_host()}-{os.getpid()}.{secrets.token_hex(4)}.tmp"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def stale_temporaries(path) -> list[os.DirEntry]:
    """The temporaries of dead writers of ``path`` (what :func:`clean_stale` removes), found without
    writing anything."""
    path = Path(path)
    pat = re.compile(r"^\." + re.escape(path.name) + r"\." + re.escape(_host()) + r"-(\d+)\.[0-9a-f]{8}\.tmp$")
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return []
    out = []
    for entry in entries:
        m = pat.match(entry.name)
        if m and not _pid_alive(int(m.group(1))):
            out.append(entry)
    return out


def clean_stale(path) -> list[Path]:
    """Remove the temporaries of dead writers of ``path``; return what was removed.

    A temporary belongs to ``path`` when its name is ``.NAME.<host>-<pid>.<token>.tmp`` (a file, or
    a folder made by :func:`make_temp_dir`); it is stale when ``<host>`` is this machine and no
    process ``<pid>`` is alive.  Anything else beside ``path`` is left alone.
    """
    removed: list[Path] = []
    for entry in stale_temporaries(path):
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
        except FileNotFoundError:  # another cleaner got there first
            continue
        except OSError:
            continue
        removed.append(Path(entry.path))
    return removed


def _fsync_path(path: Path, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # some filesystems cannot fsync a folder
        if not directory or exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _fsync_tree(path: Path) -> None:
    if path.is_dir():
        for root, _dirs, files in os.walk(path):
            for f in files:
                _fsync_path(Path(root) / f)
            _fsync_path(Path(root), directory=True)
    else:
        _fsync_path(path)


def os_problem(exc: OSError) -> str:
    """A short reason for a failed write: "no space left on the device", "read-only file system" ..."""
    code = getattr(exc, "errno", None)
    if code in (errno.ENOSPC, getattr(errno, "EDQUOT", -1)):
        return "no space left on the device"
    if code == errno.EROFS:
        return "read-only file system"
    if code in (errno.EACCES, errno.EPERM):
        return "permission denied (the folder is not writable)"
    if code == errno.EISDIR:
        return "is a folder, not a file"
    if code == errno.ENOTDIR:
        return "a component of the path is not a folder"
    return exc.strerror or str(exc)


def disk_full(folder, need: int = 2**20) -> bool:
    """True when the file system of ``folder`` has less than ``need`` bytes left for this user."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < need


def write_target(path) -> Path:
    """The file that a write to ``path`` replaces: the target of a symbolic link (the link itself is
    kept), the path otherwise.  A folder, device, pipe or socket is refused with an
    :class:`~triaxds.exceptions.ArchiveError`: a rename would put a regular file in its place."""
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise ArchiveError(f"{path}: is a folder; give the name of a file to write")
    if path.exists() and not path.is_file():
        raise ArchiveError(
            f"{path}: is not a regular file (a device, pipe or socket); give the name of a file to write"
        )
    return path


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the folder of ``path``; on success it is fsynced and renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.  The file gets the
    mode a plain :func:`open` would give (the umask applies; an existing target's mode is kept), and
    stale temporaries of killed writers of ``path`` are removed first (:func:`clean_stale`).

    >>> with atomic_path("out.nc") as tmp:   # doctest: +SKIP
    ...     ds.to_netcdf(tmp)
    """
    path = write_target(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot create its folder: {os_problem(exc)}") from None
    clean_stale(path)
    try:
        mode = os.stat(path).st_mode & 0o7777
    except OSError:
        mode = None
    while True:
        tmp = path.parent / _temp_name(path)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
            break
        except FileExistsError:  # pragma: no cover - 32-bit token collision
            continue
        except OSError as exc:
            raise ArchiveError(f"{path}: cannot write in {path.parent}: {os_problem(exc)}") from None
    os.close(fd)
    try:
        try:
            yield tmp
            if mode is not None:  # set last: a read-only mode would stop the writer
                os.chmod(tmp, mode)
            _fsync_tree(tmp)
            os.replace(tmp, path)
            _fsync_path(path.parent, directory=True)
        except ArchiveError:
            raise
        except OSError as exc:  # ENOSPC, EROFS, EACCES ... named in one line; the old file is kept
            if exc.errno is None or exc.errno < 0:  # HDF5/netCDF codes hide the cause
                if not disk_full(path.parent):
                    raise
                raise ArchiveError(f"{path}: writing failed: no space left on the device ({exc})") from None
            if exc.errno in (errno.EACCES, errno.EPERM) and os.access(path.parent, os.W_OK) and disk_full(path.parent):
                # netCDF-C reports an HDF5 file it could not create on a full disk as EACCES
                raise ArchiveError(f"{path}: writing failed: no space left on the device ({exc})") from None
            raise ArchiveError(f"{path}: writing failed: {os_problem(exc)}") from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


#: ``ioctl`` request of Linux's ``FICLONE``: make a file share another's extents (a reflink copy)
_FICLONE = 0x40049409


def copy_bytes(src, dst) -> str:
    """Copy the bytes of the file ``src`` onto the file ``dst`` (created or emptied); return how.

    ``"reflink"``: the file system shares the extents (btrfs, XFS, OCFS2 ...: ``ioctl FICLONE``, what
    ``cp --reflink=auto`` does), O(1) whatever the size, the blocks copied only when one file is written;
    ``"copy"``: elsewhere (ext4, tmpfs) the kernel copies them (:func:`shutil.copyfile`: ``sendfile``, no
    round trip through Python), at the speed of the page cache.  Either way nothing is decoded.
    """
    import fcntl  # POSIX only, as in locked()

    with open(src, "rb") as fsrc, open(dst, "wb") as fdst:
        try:
            fcntl.ioctl(fdst.fileno(), _FICLONE, fsrc.fileno())
            return "reflink"
        except OSError:  # EOPNOTSUPP (ext4), EXDEV (another file system), EINVAL ...: copy the blocks
            pass
    shutil.copyfile(src, dst)
    return "copy"


def make_temp_dir(path) -> Path:
    """Create an empty folder ``.NAME.<pid>.<token>.tmp`` beside ``path`` with the umask's mode (0755).

    For outputs that are folders (a report's figures): fill it, then :func:`os.replace` it onto
    ``path``.  A killed writer's folder is removed by :func:`clean_stale` on the next write.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    while True:
        tmp = path.parent / _temp_name(path)
        try:
            os.mkdir(tmp, 0o777)  # the umask applies, unlike tempfile.mkdtemp's 0700
            return tmp
        except FileExistsError:  # pragma: no cover
            continue


def lock_path(path) -> Path:
    """The advisory lock file of ``path``: ``.NAME.lock`` in the same folder."""
    path = Path(path)
    return path.parent / f".{path.name}.lock"


@contextlib.contextmanager
def locked(path, timeout: float | None = None):
    """Hold the advisory write lock of ``path`` (``fcntl.flock`` on :func:`lock_path`).

    Re-entrant within a thread; other threads and processes wait, up to ``timeout`` seconds (default
    :data:`LOCK_TIMEOUT`, environment variable ``TRIAXDS_LOCK_TIMEOUT``), then
    :class:`~triaxds.exceptions.ArchiveError` names the file.  The lock dies with its process, so a
    killed writer never blocks the next one.  On a filesystem without ``flock`` the write goes on
    unlocked.
    """
    import fcntl

    path = write_target(path)  # a link and its target share one lock
    lp = lock_path(path)
    key = os.path.realpath(lp)
    held = getattr(_held, "paths", None)
    if held is None:
        held = _held.paths = {}
    if key in held:
        held[key] += 1
        try:
            yield lp
        finally:
            held[key] -= 1
        return
    timeout = lock_timeout() if timeout is None else float(timeout)
    try:
        lp.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)  # never through a planted link
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ArchiveError(
                f"{path}: its lock file {lp} is a symbolic link, which triaxds does not follow; remove it"
            ) from None
        raise ArchiveError(f"{path}: cannot write in {lp.parent} (lock file {lp.name}): {os_problem(exc)}") from None
    try:
        deadline = time.monotonic() + timeout
        locked_ok = True
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise ArchiveError(
                        f"{path}: another process is writing it (lock {lp.name} held for more than "
                        f"{timeout:g} s); try again when it has finished"
                    ) from None
                time.sleep(_POLL)
            except OSError as exc:
                if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    locked_ok = False
                    break
                raise
        held[key] = 1
        try:
            yield lp
        finally:
            del held[key]
            if locked_ok:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def refuse_input_as_output(output, *inputs, what: str = "output") -> None:
    """An :class:`~triaxds.exceptions.ArchiveError` when ``output`` is one of ``inputs`` (the same file,
    through any path or link): one wrong option must never write a report, an export or a parameter file
    over the archive it was made from."""
    out = Path(output)
    for inp in inputs:
        if inp is None or not isinstance(inp, (str, os.PathLike)):
            continue
        src = Path(inp)
        same = out.exists() and src.exists() and os.path.samefile(out, src)
        if same or out.resolve() == src.resolve():
            raise ArchiveError(f"{out}: the {what} is the input {src}; give the {what} a name of its own")


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


__all__ = [
    "LOCK_TIMEOUT",
    "LOCK_TIMEOUT_ENV",
    "atomic_path",
    "clean_stale",
    "copy_bytes",
    "disk_full",
    "lock_path",
    "lock_timeout",
    "locked",
    "make_temp_dir",
    "os_problem",
    "refuse_input_as_output",
    "stale_temporaries",
    "write_target",
    "write_text",
]

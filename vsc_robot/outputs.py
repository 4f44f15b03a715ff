"""Output directories, written so that nothing a user types deletes or loses their files.

Every command that writes results (``run``, ``sweep``, ``ch2``, ``ch3``, ``compare-ch2``, ``design``,
``report``) writes through this module:

* :func:`is_safe_name` -- a run (or sweep) name is one safe path component: no separator, not ``.``
  or ``..``, not hidden, at most :data:`MAX_NAME_LEN` characters.
* :func:`atomic_dir` -- a directory is written under a hidden temporary name next to its final
  place and published in one step once complete, with a ``manifest.json`` (size and SHA-256 of every
  file). An error or an interrupt removes the temporary; the final name never holds a partial result.
* :func:`atomic_file` -- the same for one file (``summary.csv``, ``design_<name>.json``).
* :func:`remove_stale` -- temporaries left behind by killed processes are removed later, but only
  those that lie in the directory being written, carry this module's temporary-name pattern, and
  belong to a process of this host that is provably dead (its pid no longer exists).
* :class:`DirectoryLock` -- an OS-level lock (``flock``) that keeps a second sweep out of a sweep
  directory in use; the kernel releases it when its holder dies, however it dies.
* :func:`verify_manifest` -- what resuming checks before it trusts a directory's files.

**Replacing an existing directory.** On Linux, ``renameat2(RENAME_EXCHANGE)`` swaps the complete new
directory and the old one in one system call; the old one, now under the temporary name, is removed
after. At every instant the final name holds a complete result (the old one, then the new one). Where
the call is missing or the file system refuses it (``last_replace_method()`` tells which ran), the old
directory is renamed to a hidden ``.<name>.old-...`` name first and the new one renamed into place
second; if the process dies between the two, the old result survives under that name and the next
write into the same directory renames it back. Either way only a directory that vsc-robot wrote is
replaced: every entry must be listed in its manifest or be a file name vsc-robot writes, otherwise the
write stops with an error and touches nothing.

Atomic means with respect to crashes and interrupts of the writing process (files are not fsync'ed:
after a power loss, resuming finds a damaged file through its manifest and recomputes it).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import re
import secrets
import shlex
import shutil
import signal
import socket
import stat
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

from vsc_robot import checksum
from vsc_robot.errors import OutputError

#: Longest run or sweep name: leaves room for the temporary-name decoration within NAME_MAX (255 bytes).
MAX_NAME_LEN = 200
NAME_RULE = f"letters, digits and _.=,+- only (1 to {MAX_NAME_LEN} of them, not starting with '.')"
_NAME_RE = re.compile(r"[A-Za-z0-9_=,+\-][A-Za-z0-9_.=,+\-]*")
MANIFEST = "manifest.json"
WRITTEN_BY = "vsc-robot"
#: Names vsc-robot writes into each kind of output directory. A directory whose manifest says it is of
#: another kind is never replaced; one from before manifests existed counts as vsc-robot's if every entry
#: matches its kind's pattern.
KNOWN_OUTPUT = {
    "run": re.compile(r"^(?:(?:metrics|scenario|failed|comparison|manifest)\.json|trajectory\.npz|recording\.rrd"
                      r"|figures|fig2_\d+_[A-Za-z0-9_.=,+\-]*\.png|ch3_[A-Za-z0-9_.=,+\-]*\.png|torque\.png)$"),
    "figures": re.compile(r"^(?:(?:fits|manifest)\.json|(?:fig4_\d+|sweep)_[A-Za-z0-9_.=,+\-]*\.png)$"),
}

_HOST = re.sub(r"[^A-Za-z0-9_.\-]", "_", socket.gethostname())[:32] or "host"
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<host>[A-Za-z0-9_.\-]+)-(?P<pid>\d+)"
                      r"-(?P<token>[0-9a-f]{8})(?:\.[A-Za-z0-9]+)?$")
_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100
_last_method = "none"


# --------------------------------------------------------------------------- names


def is_safe_name(name: object) -> bool:
    """True if ``name`` is a safe run or sweep name (see :data:`NAME_RULE`)."""
    return isinstance(name, str) and 0 < len(name) <= MAX_NAME_LEN and _NAME_RE.fullmatch(name) is not None


def _is_component(name: str) -> bool:
    # The structural minimum for any directory this module creates or replaces (a user-chosen figure
    # directory may have spaces): one non-empty path component that is not '.' or '..'.
    return (bool(name) and name not in (".", "..") and "/" not in name and "\0" not in name
            and (os.altsep is None or os.altsep not in name) and len(os.fsencode(name)) <= 255 - 64)


def _check_component(root: Path, name: str, strict: bool) -> Path:
    ok = is_safe_name(name) if strict else _is_component(name)
    if not ok:
        rule = NAME_RULE if strict else "one path component, not '.' or '..'"
        raise OutputError(f"{root}/{name}: the name {name!r} is not {rule}; nothing was written")
    return root / name


# --------------------------------------------------------------------------- opens that follow no link

#: Largest manifest read (a run's lists a few files; a sweep's many runs each have their own).
MAX_MANIFEST_BYTES = 16 << 20


def safe_relpath(rel: object) -> bool:
    """True if ``rel`` is a relative path of plain components ('/'-separated; no '', '.', '..', NUL, backslash):
    what a manifest entry may name (anything else could lead out of the directory)."""
    if not isinstance(rel, str) or not rel or rel.startswith("/") or "\0" in rel or "\\" in rel:
        return False
    return all(part not in ("", ".", "..") for part in rel.split("/"))


def check_own_path(root: str | Path, path: str | Path) -> Path:
    """Refuses a path vsc-robot derived below ``root`` (a sweep's ``runs``, a lock, a figure directory) if any
    existing component from ``root`` down is a symbolic link, or a parent is not a directory: writing through
    it would land outside the output directory. ``root`` itself is the user's choice and may be a link.

    Returns:
        ``path`` as a Path. Raises OutputError naming the link.
    """
    root, path = Path(root), Path(path)
    try:
        rel = path.relative_to(root)
    except ValueError:
        raise OutputError(f"{path}: not inside {root}; vsc-robot writes only below its output directory") from None
    cur = root
    for i, part in enumerate(rel.parts):
        if part in ("", ".", ".."):
            raise OutputError(f"{path}: '{part}' in a path vsc-robot derived; refusing it")
        cur = cur / part
        try:
            st = os.lstat(cur)
        except FileNotFoundError:
            return path  # created later, by a mkdir that follows no link
        except OSError as exc:
            raise OutputError(f"{cur}: {describe_os_error(exc)}") from None
        if stat.S_ISLNK(st.st_mode):
            raise OutputError(f"{cur}: is a symbolic link; vsc-robot does not follow links inside its output "
                              "directory (it could lead outside); it is left alone: remove it or choose another --out")
        if i < len(rel.parts) - 1 and not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{cur}: is not a directory; it is left alone (choose another --out or --name)")
    return path


def _open_below(directory: Path, rel: str) -> int:
    """A read-only descriptor of the regular file ``directory/rel``, opened component by component with
    ``O_NOFOLLOW`` relative to directory descriptors: no link is followed, nothing outside is reached.
    Raises OSError (ELOOP for a link, EINVAL for a bad name or a file that is not regular)."""
    if not safe_relpath(rel):
        raise OSError(errno.EINVAL, "not a plain relative path", rel)
    parts = rel.split("/")
    dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for part in parts[:-1]:
            nfd = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dfd)
            os.close(dfd)
            dfd = nfd
        fd = os.open(parts[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=dfd)
    finally:
        os.close(dfd)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, "not a regular file", rel)
    return fd


def read_own(path: str | Path, limit: int = MAX_MANIFEST_BYTES) -> bytes:
    """The bytes of a file vsc-robot wrote (a manifest, metrics.json, ...): refuses a symbolic link or anything
    but a regular file, and more than ``limit`` bytes. Raises OSError."""
    path = Path(path)
    fd = _open_below(path.parent, path.name)
    try:
        if os.fstat(fd).st_size > limit:
            raise OSError(errno.EFBIG, f"larger than {limit} bytes", str(path))
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def open_user_file(path: str | Path, what: str, limit: int) -> bytes:
    """The bytes of a file the user named (a path table, a model): read only if it is a regular file (a FIFO
    or a device is refused by its type, before any read) of at most ``limit`` bytes. Links are followed: the
    user chose the name. Raises OSError whose message never holds the file's content."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
            raise OSError(errno.EINVAL, f"is {kind}, not a regular {what}", str(path))
        if st.st_size > limit:
            raise OSError(errno.EFBIG, f"is {st.st_size / 2**20:.1f} MiB; a {what} is at most "
                                       f"{limit / 2**20:.0f} MiB", str(path))
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- temporaries


def _temp_path(root: Path, name: str, kind: str = "tmp", suffix: str = "") -> Path:
    return root / f".{name}.{kind}-{_HOST}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"


def _pid_alive(pid: int) -> bool:
    if pid <= 0 or pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError):  # EPERM: alive, another user's; anything odd: assume alive
        return True
    return True


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _remove_owned(path: Path, root: Path) -> None:
    """Removes a temporary this module made in ``root``; refuses anything else (the last line of defence)."""
    if _TEMP_RE.match(path.name) is None or not _same_dir(path.parent, root):
        raise OutputError(f"refusing to remove {path}: not a vsc-robot temporary inside {root}")
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
    else:
        shutil.rmtree(path)


def remove_stale(root: str | Path, name: str | None = None) -> list[Path]:
    """Removes temporaries in ``root`` left by dead processes of this host (all, or those of ``name``).

    A temporary is this module's hidden ``.<name>.tmp-<host>-<pid>-<token>`` entry. One is removed
    only if ``<host>`` is this host and no process ``<pid>`` exists. A ``.<name>.old-...`` entry whose
    ``<name>`` is missing is the old result of a replace cut between its two renames: it is renamed
    back. Best effort: what cannot be removed now stays for a later call.

    Args:
        root: The directory being written (nothing outside it is looked at).
        name: Only temporaries of this final name (None: all).

    Returns:
        The temporaries removed or restored.
    """
    root = Path(root)
    try:
        entries = [e.name for e in os.scandir(root)]
    except OSError:
        return []
    done = []
    # A temporary's name starts with "." (and ".<name>." for one name): a sweep's root holds thousands of runs,
    # and each run's publication calls this, so the pattern is matched only where it can match.
    prefix = "." if name is None else f".{name}."
    for entry in entries:
        if not entry.startswith(prefix):
            continue
        m = _TEMP_RE.match(entry)
        if m is None or (name is not None and m["name"] != name):
            continue
        if m["host"] != _HOST or _pid_alive(int(m["pid"])):
            continue
        path = root / entry
        try:
            if m["kind"] == "old" and _is_component(m["name"]) and not os.path.lexists(root / m["name"]):
                os.rename(path, root / m["name"])
            else:
                _remove_owned(path, root)
        except OSError:
            continue  # gone already (another process cleaned it) or not removable now
        done.append(path)
    return done


# --------------------------------------------------------------------------- signals


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Holds SIGINT and SIGTERM back for the duration of a few renames, then delivers them.

    An interrupt can then not cut a publish or a clean-up in the middle. Outside the main thread
    (where handlers cannot be set) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            prev = signal.signal(sig, lambda signum, frame: pending.append(signum))
        except (ValueError, OSError):
            continue
        if prev is None:  # installed outside Python: cannot be restored, so leave it in place
            signal.signal(sig, signal.SIG_DFL)
            continue
        old[sig] = prev
    try:
        yield
    finally:
        for sig, prev in old.items():
            signal.signal(sig, prev)
        for sig in dict.fromkeys(pending):
            signal.raise_signal(sig)


# --------------------------------------------------------------------------- renames


def _libc_renameat2():
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2_fn = _libc_renameat2() if sys.platform.startswith("linux") else None


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """renameat2(src, dst, flags); False if this system or file system does not support the flags."""
    if _renameat2_fn is None:
        return False
    if _renameat2_fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(src), None, str(dst))


def last_replace_method() -> str:
    """How the last replace of an existing directory ran: ``"renameat2"`` (one atomic exchange),
    ``"rename"`` (the two-rename fallback) or ``"none"`` (nothing replaced yet in this process)."""
    return _last_method


def _check_replaceable(final: Path, kind: str) -> None:
    """Refuses to replace anything but a directory vsc-robot wrote, of the same kind (see the module docstring).

    Every entry below ``final`` must be vsc-robot's: listed in its manifest (or, in a run's ``figures/``, in
    the figures' own manifest), an export it recorded there with the same SHA-256 (``vsc-robot export``'s
    trajectory.csv), or a temporary of this module (a killed ``report`` leaves one); a directory from before
    manifests existed counts as vsc-robot's if every entry matches its kind's pattern. Nothing else is removed
    by a replace: one user file anywhere below stops the write and touches nothing.
    """
    if final.is_symlink() or not final.is_dir():
        raise OutputError(f"{final}: exists and is not a directory vsc-robot wrote; it is left alone "
                          "(move it away or choose another name or --out)")
    manifest = _read_manifest(final)
    if manifest is not None:
        theirs = manifest.get("kind", "run")
        if theirs != kind:
            raise OutputError(f"{final}: holds vsc-robot {theirs} output, which {kind} output does not replace; "
                              "it is left alone (choose another name or --out)")
    foreign = _foreign_entries(final, kind, manifest)
    if foreign:
        raise OutputError(f"{final}: exists and holds files vsc-robot did not write (e.g. {foreign[0]!r}); it is "
                          "left alone (move it away or choose another name or --out)")


def _foreign_entries(directory: Path, kind: str, manifest: dict | None) -> list[str]:
    """Entries below ``directory`` that vsc-robot did not write (relative paths, sorted)."""
    if manifest is not None:
        listed = {str(k) for k in manifest["files"]} | {MANIFEST}
        exports = manifest.get("exports") if isinstance(manifest.get("exports"), dict) else {}
    else:
        listed, exports = set(), {}
    foreign = []
    for dirpath, dirnames, filenames in os.walk(directory):
        rel_dir = os.path.relpath(dirpath, directory)
        prefix = "" if rel_dir == "." else rel_dir.replace(os.sep, "/") + "/"
        for d in list(dirnames):
            rel = prefix + d
            full = Path(dirpath) / d
            if not prefix and _TEMP_RE.match(d):
                dirnames.remove(d)  # this module's temporary (a killed writer's): its own leftover
            elif full.is_symlink():
                foreign.append(rel)
                dirnames.remove(d)
            elif not prefix and d == "figures" and kind == "run":
                dirnames.remove(d)
                foreign += ["figures/" + e for e in _foreign_entries(full, "figures", _read_manifest(full))
                            if not (manifest is not None and "figures/" + e in listed)]
            elif not any(k.startswith(rel + "/") for k in listed) and not (manifest is None and not prefix
                                                                            and KNOWN_OUTPUT[kind].match(d)):
                foreign.append(rel)
                dirnames.remove(d)
        for f in filenames:
            rel = prefix + f
            if rel in listed or (not prefix and _TEMP_RE.match(f)):
                continue
            if rel in exports and _export_matches(Path(dirpath) / f, exports[rel]):
                continue
            if manifest is None and not prefix and KNOWN_OUTPUT[kind].match(f) and not (Path(dirpath) / f).is_symlink():
                continue
            foreign.append(rel)
    return sorted(foreign)


def _export_matches(path: Path, entry: object) -> bool:
    try:
        return (isinstance(entry, dict) and os.lstat(path).st_size == entry.get("bytes")
                and _sha256_below(path.parent, path.name) == entry.get("sha256"))
    except OSError:
        return False


def record_export(path: str | Path) -> bool:
    """Records a file vsc-robot exported into one of its own directories (``vsc-robot export``'s CSV in a run
    directory) in that directory's manifest, under ``exports`` with its size and SHA-256, so that a later
    replace of the directory knows it as vsc-robot's (a user's edit of it makes it the user's again).

    Returns:
        True if ``path``'s directory has a vsc-robot manifest and the export was recorded.
    """
    path = Path(path)
    directory = path.parent
    manifest = _read_manifest(directory)
    if manifest is None:
        return False
    exports = manifest.get("exports") if isinstance(manifest.get("exports"), dict) else {}
    exports[path.name] = {"bytes": os.lstat(path).st_size, "sha256": _sha256_below(directory, path.name)}
    manifest["exports"] = exports
    with atomic_file(directory / MANIFEST) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))
    return True


def check_own_files(directory: str | Path, names: tuple[str, ...], kind: str) -> None:
    """Refuses a directory into which a command (of ``kind``, e.g. ``"advise"``) would write the files ``names``
    unless each existing one is its own: recorded in the directory's manifest of that kind with the same
    SHA-256. A link, a directory of another kind (a run's), or a user's file of the same name stops it."""
    directory = Path(directory)
    if not os.path.lexists(directory):
        return
    if directory.is_symlink() or not directory.is_dir():
        raise OutputError(f"{directory}: exists and is not a directory vsc-robot wrote; it is left alone "
                          "(choose another --out)")
    manifest = _read_manifest(directory)
    if manifest is not None and manifest.get("kind", "run") != kind:
        raise OutputError(f"{directory}: holds vsc-robot {manifest.get('kind', 'run')} output, not {kind} output; it "
                          "is left alone (choose another --out)")
    if manifest is None and os.path.lexists(directory / MANIFEST):
        raise OutputError(f"{directory}/{MANIFEST}: not a manifest vsc-robot wrote; the directory is left alone "
                          "(choose another --out)")
    files = manifest["files"] if manifest is not None else {}
    for name in names:
        p = directory / name
        if not os.path.lexists(p):
            continue
        entry = files.get(name)
        if not (isinstance(entry, dict) and _export_matches(p, entry)):
            raise OutputError(f"{p}: exists and is not a file vsc-robot wrote (or it was edited since); it is left "
                              "alone (move it away or choose another --out)")


def record_own_files(directory: str | Path, names: tuple[str, ...], kind: str) -> None:
    """Writes ``directory/manifest.json`` of ``kind`` listing the files ``names`` (size, SHA-256) as vsc-robot's."""
    directory = Path(directory)
    files = {n: {"bytes": os.lstat(directory / n).st_size, "sha256": _sha256_below(directory, n)}
             for n in names if os.path.lexists(directory / n)}
    with atomic_file(directory / MANIFEST) as tmp:
        tmp.write_text(json.dumps({"written_by": WRITTEN_BY, "kind": kind, "files": files}, indent=1))


def _remove_replaced(path: Path, root: Path, final: Path) -> None:
    """Removes the replaced old result; if the OS refuses (an immutable file, a read-only mount), the new one
    is in place all the same: say so, and where the old one is left (a later write retries the removal)."""
    try:
        _remove_owned(path, root)
    except OSError as exc:
        print(f"vsc-robot: warning: {final}: the new result is in place; the previous one could not be removed "
              f"({describe_os_error(exc)}) and is left at {path}", file=sys.stderr, flush=True)


def _publish_dir(tmp: Path, final: Path, root: Path, kind: str) -> None:
    global _last_method
    for _ in range(100):  # another process may create or replace ``final`` at the same time: retry
        if not os.path.lexists(final):
            try:
                if _renameat2(tmp, final, _RENAME_NOREPLACE):
                    return
                os.rename(tmp, final)  # replaces at most an empty directory
                return
            except OSError as exc:
                if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
                continue
        _check_replaceable(final, kind)
        if _renameat2(tmp, final, _RENAME_EXCHANGE):
            _last_method = "renameat2"
            _remove_replaced(tmp, root, final)  # the old directory, now under the temporary name
            return
        _last_method = "rename"
        old = _temp_path(root, final.name, "old")
        try:
            os.rename(final, old)
        except FileNotFoundError:
            continue
        try:
            os.rename(tmp, final)
        except BaseException:
            os.rename(old, final)  # put the old result back
            raise
        _remove_replaced(old, root, final)
        return
    raise OutputError(f"{final}: replaced by other processes 100 times while publishing; giving up")


# --------------------------------------------------------------------------- manifests


def _read_manifest(directory: Path) -> dict | None:
    """The directory's manifest if it is a readable vsc-robot manifest, else None."""
    try:  # never through a link: a manifest is vsc-robot's own file
        manifest = json.loads(read_own(directory / MANIFEST).decode())
    except (OSError, ValueError, RecursionError):
        return None
    if (not isinstance(manifest, dict) or manifest.get("written_by") != WRITTEN_BY
            or not isinstance(manifest.get("files"), dict)):
        return None
    return manifest


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _sha256_below(directory: Path, rel: str) -> str:
    """SHA-256 of ``directory/rel`` opened by :func:`_open_below` (no link followed, nothing outside)."""
    h = hashlib.sha256()
    fd = _open_below(directory, rel)
    with os.fdopen(fd, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _crc32_below(directory: Path, rel: str) -> str:
    """CRC-32 of ``directory/rel`` (8 hex digits) opened by :func:`_open_below`, as :func:`_sha256_below`."""
    crc = 0
    fd = _open_below(directory, rel)
    with os.fdopen(fd, "rb") as f:
        while chunk := f.read(1 << 20):
            crc = checksum.crc32(chunk, crc)  # the writer's fast CRC-32 (zlib's value), 1 MB at a time
    return f"{crc:08x}"


def write_manifest(directory: Path, kind: str = "run", digests: dict[str, dict] | None = None) -> None:
    """Writes ``directory/manifest.json``: its kind, and the size and a checksum of every file below it (paths
    relative, '/').

    The checksum is the file's SHA-256, read back here; or, for a file in ``digests`` (relative path ->
    ``{"bytes", "crc32"}``: what its writer computed as it wrote it, e.g. :meth:`Trajectory.save
    <vsc_robot.trajectory.Trajectory.save>`) whose size on disk is the one stated, that CRC-32 without
    reading the file again. Either detects a truncated or damaged file (:func:`verify_manifest`); SHA-256 would
    also resist a deliberate forgery, which an unsigned manifest cannot anyway.
    """
    files = {}
    digests = digests or {}
    for dirpath, dirnames, filenames in os.walk(directory):
        dirnames.sort()
        for fn in sorted(filenames):
            p = Path(dirpath) / fn
            rel = p.relative_to(directory).as_posix()
            if rel == MANIFEST:
                continue
            size = p.stat().st_size
            known = digests.get(rel)
            if known is not None and known.get("bytes") == size and isinstance(known.get("crc32"), str):
                files[rel] = {"bytes": size, "crc32": known["crc32"]}
            else:
                files[rel] = {"bytes": size, "sha256": _sha256(p)}
    (directory / MANIFEST).write_text(json.dumps({"written_by": WRITTEN_BY, "kind": kind, "files": files},
                                                 indent=1))


def verify_manifest(directory: str | Path, required: tuple[str, ...] = ()) -> str | None:
    """Checks every file a directory's manifest lists (size, then SHA-256) and that ``required`` are listed.

    Returns:
        None if everything matches, else the first reason it does not (for messages and logs).
    """
    directory = Path(directory)
    manifest = _read_manifest(directory)
    if manifest is None:
        return f"no readable vsc-robot {MANIFEST}"
    files = manifest["files"]
    for rel in required:
        if rel not in files:
            return f"{rel} is not in {MANIFEST}"
    for rel, entry in files.items():
        # An entry is opened below the directory only, component by component, no link followed: a manifest
        # naming '../../etc/hostname' (or a link planted in the run) makes the run redone, never read there.
        if not safe_relpath(rel):
            return f"{MANIFEST}: entry {str(rel)[:80]!r} is not a plain path inside the directory"
        try:
            fd = _open_below(directory, rel)
            try:
                size = os.fstat(fd).st_size
            finally:
                os.close(fd)
            if size != entry["bytes"]:
                return f"{rel}: {size} bytes, {MANIFEST} says {entry['bytes']}"
            if "sha256" in entry or "crc32" not in entry:
                if _sha256_below(directory, rel) != entry["sha256"]:
                    return f"{rel}: content differs from {MANIFEST} (SHA-256)"
            elif _crc32_below(directory, rel) != entry["crc32"]:
                return f"{rel}: content differs from {MANIFEST} (CRC-32)"
        except OSError as exc:
            return f"{rel}: {'a symbolic link' if exc.errno == errno.ELOOP else exc.strerror or exc}"
        except (KeyError, TypeError):
            return f"{MANIFEST}: bad entry for {rel}"
    return None


# --------------------------------------------------------------------------- atomic writers


def describe_os_error(exc: BaseException, where: Path | None = None) -> str:
    """One line for an OS failure: the cause, and the free space when the disk is full."""
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
        if exc.errno in (errno.ENOSPC, errno.EDQUOT) and where is not None:
            with contextlib.suppress(OSError):
                text += f" ({shutil.disk_usage(_existing_ancestor(where)).free / 2**20:.0f} MiB free)"
        return text
    return f"{type(exc).__name__}: {exc}"


def _existing_ancestor(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def make_dirs(root: str | Path) -> Path:
    """Creates ``root`` (and parents); an OS failure becomes an :class:`OutputError` naming it."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{root}: is a file, not a directory") from None
    except OSError as exc:
        raise OutputError(f"{root}: cannot create the directory: {describe_os_error(exc, root)}") from None
    if not root.is_dir():
        raise OutputError(f"{root}: is a file, not a directory")
    return root


def check_target(root: str | Path, name: str, *, strict: bool = True, kind: str = "run") -> Path:
    """What :func:`atomic_dir` will refuse, checked up front (nothing is written): an unsafe name, or an
    existing ``root/name`` that vsc-robot did not write as ``kind`` output. Returns ``root/name``."""
    final = _check_component(Path(root), name, strict)
    if os.path.lexists(final):
        _check_replaceable(final, kind)
    return final


@contextlib.contextmanager
def atomic_dir(root: str | Path, name: str, *, strict: bool = True, kind: str = "run",
               digests: dict[str, dict] | None = None) -> Iterator[Path]:
    """Writes the directory ``root/name`` atomically: yields an empty temporary directory to fill.

    On normal exit of the ``with`` block the temporary gets its ``manifest.json`` and replaces
    ``root/name`` in one step (see the module docstring); on any exception, ``KeyboardInterrupt``
    included, it is removed and the exception goes on (an OS failure as :class:`OutputError`).

    Args:
        root: Parent directory (created if missing).
        name: Final directory name: :data:`NAME_RULE` if ``strict``, else any single path component.
        strict: Apply the run-name rule to ``name``.
        kind: ``"run"`` (a run, or a chapter experiment) or ``"figures"`` (a report): only a directory of the
            same kind is replaced.
        digests: Checksums the caller's writers computed, filled in during the ``with`` block (relative path ->
            ``{"bytes", "crc32"}``): the manifest takes them instead of reading those files again
            (:func:`write_manifest`).

    Yields:
        The temporary directory (inside ``root``).
    """
    root = Path(root)
    final = _check_component(root, name, strict)
    make_dirs(root)
    if os.path.lexists(final):
        _check_replaceable(final, kind)
    remove_stale(root, name)
    tmp = _temp_path(root, name)
    try:
        try:
            tmp.mkdir()
            yield tmp
            write_manifest(tmp, kind, digests)
            with deferred_signals():
                _publish_dir(tmp, final, root, kind)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{final}: could not write: {describe_os_error(exc, root)}; nothing was "
                              "replaced") from exc
    except BaseException:
        with deferred_signals():
            if os.path.lexists(tmp):
                with contextlib.suppress(OSError):
                    _remove_owned(tmp, root)
        raise


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Writes one file atomically: yields a temporary path (same directory, same suffix) to write; on
    normal exit it replaces ``path``, on any exception it is removed (OS failures as OutputError)."""
    path = Path(path)
    root = path.parent
    _check_component(root, path.name, strict=False)
    make_dirs(root)
    if path.is_symlink() or (path.exists() and not path.is_file()):
        raise OutputError(f"{path}: exists and is not a file vsc-robot wrote; it is left alone")
    remove_stale(root, path.name)
    tmp = _temp_path(root, path.name, suffix=path.suffix)
    try:
        try:
            yield tmp
            with deferred_signals():
                os.replace(tmp, path)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{path}: could not write: {describe_os_error(exc, root)}") from exc
    except BaseException:
        with deferred_signals():
            if os.path.lexists(tmp):
                with contextlib.suppress(OSError):
                    _remove_owned(tmp, root)
        raise


@contextlib.contextmanager
def recording_errors(path: str | Path) -> Iterator[None]:
    """Turns a Rerun file-writer failure (a ``RuntimeError`` from its native writer thread, e.g. "File-writer
    thread shut down prematurely" when the disk is full) into a one-line :class:`OutputError`."""
    # A temporary's name (the file's, or its run directory's): say the name it is written for.
    path = Path(*[m["name"] if (m := _TEMP_RE.match(part)) else part for part in Path(path).parts])
    with _native_stderr_held() as held:
        try:
            yield
        except RuntimeError as exc:
            held.drop()  # Rerun's native log lines about the same failure: the one line below says it
            raise OutputError(f"{path}: the Rerun recording could not be written ({exc}); is the disk full "
                              "or the directory read-only?") from exc
        except OSError as exc:
            held.drop()
            if isinstance(exc, OutputError):
                raise
            raise OutputError(f"{path}: the Rerun recording could not be written: {describe_os_error(exc, path)}") \
                from exc


class _Held:
    def __init__(self) -> None:
        self.dropped = False

    def drop(self) -> None:
        self.dropped = True


@contextlib.contextmanager
def _native_stderr_held() -> Iterator[_Held]:
    """Points file descriptor 2 at a temporary file while Rerun writes (its native writer logs there, not through
    Python); afterwards the lines are passed on to the real stderr unless dropped (an error then says it in one
    line). Outside the main thread, or without a usable descriptor 2, it does nothing."""
    held = _Held()
    try:
        if threading.current_thread() is not threading.main_thread():
            raise OSError
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield held
        return
    try:
        log = tempfile.TemporaryFile()
    except OSError:
        os.close(saved)
        yield held
        return
    try:
        os.dup2(log.fileno(), 2)
        try:
            yield held
        finally:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            os.dup2(saved, 2)
        if not held.dropped:
            log.seek(0)
            text = log.read(1 << 16)
            if text:
                with contextlib.suppress(OSError):
                    os.write(2, text)
    finally:
        os.close(saved)
        log.close()


def write_chapter_run(out_dir: str | Path, name: str, scenario: dict, metrics: dict,
                      write_recording: Callable[[Path], None] | None,
                      write_figures: Callable[[Path], list[Path]] | None) -> tuple[Path, ...]:
    """Publishes one chapter run as ``out_dir/<name>/`` atomically (see :func:`atomic_dir`).

    Writes ``scenario.json`` and ``metrics.json``, then ``recording.rrd`` through ``write_recording``
    and the PNGs under ``figures/`` through ``write_figures`` (each skipped when None).

    Args:
        out_dir: Output root; ``name`` must be a safe name.
        name: The run's directory name.
        scenario: The scenario as a JSON-ready dict.
        metrics: The run's metrics, JSON-ready.
        write_recording: Called with the recording's temporary path, or None for no recording.
        write_figures: Called with the temporary figure directory; returns the paths it wrote.

    Returns:
        The figure paths as published (under ``out_dir/<name>/figures``); empty without figures.
    """
    out = Path(out_dir) / name
    with atomic_dir(out_dir, name) as tmp:
        (tmp / "scenario.json").write_text(json.dumps(scenario, indent=2))
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2))
        if write_recording is not None:
            with recording_errors(out / "recording.rrd"):
                write_recording(tmp / "recording.rrd")
        figs: tuple[Path, ...] = ()
        if write_figures is not None:
            (tmp / "figures").mkdir()
            figs = tuple(out / p.relative_to(tmp) for p in write_figures(tmp / "figures"))
    return figs


# --------------------------------------------------------------------------- locks


class DirectoryLock:
    """An exclusive ``flock`` on ``directory/<lock_name>``, held while the ``with`` block runs.

    The kernel drops the lock when the holder's last descriptor closes, so a killed holder
    (SIGKILL included) never leaves a stale lock. The holder writes its pid, host, command and start
    time into the file; a refused caller gets an :class:`OutputError` that names them.

    Args:
        directory: The directory to lock (must exist).
        what: What is being locked, for the message (e.g. ``"sweep res"``).
        lock_name: Lock file name inside ``directory``.
    """

    def __init__(self, directory: str | Path, what: str, lock_name: str = ".lock"):
        self.path = Path(directory) / lock_name
        self.what = what
        self._fd: int | None = None

    def __enter__(self) -> "DirectoryLock":
        import fcntl

        fd = self._open()
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self._holder(fd)
            os.close(fd)
            raise OutputError(f"{self.what}: {self.path.parent} is in use by a running sweep ({holder}); wait "
                              "for it to finish or stop it, then run this command again") from None
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "command": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "",
                "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
        self._fd = fd
        return self

    def _open(self) -> int:
        """The lock file, opened relative to its directory's descriptor with ``O_NOFOLLOW``: a symbolic link
        (or a second hard link to some other file) planted under the lock's name is refused, never written."""
        try:
            dfd = os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError as exc:
            why = "is a symbolic link" if exc.errno in (errno.ELOOP, errno.ENOTDIR) else describe_os_error(exc)
            raise OutputError(f"{self.path.parent}: {why}; the lock file is not created there") from None
        try:
            fd = os.open(self.path.name, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC,
                         0o644, dir_fd=dfd)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise OutputError(f"{self.path}: is a symbolic link; vsc-robot does not write its lock through a "
                                  "link (remove it)") from None
            raise OutputError(f"{self.path}: cannot create the lock file: {describe_os_error(exc, self.path)}") \
                from None
        finally:
            os.close(dfd)
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            why = "is not a regular file" if not stat.S_ISREG(st.st_mode) else "has other hard links"
            raise OutputError(f"{self.path}: {why}; vsc-robot does not write its lock into it (remove it)")
        return fd

    @staticmethod
    def _holder(fd: int) -> str:
        try:
            info = json.loads(os.pread(fd, 65536, 0).decode() or "{}")
            return (f"pid {info['pid']} on {info['host']}, started {info['started']}: {info['command']}")
        except (OSError, ValueError, KeyError, TypeError):
            return "a process that has not written its name yet"

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

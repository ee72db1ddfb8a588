"""Atomic file writes: a temporary file in the target's folder, then a rename.

    atomic_write(path, write)                         # one file
    atomic_write_many([(path, write, binary), ...])   # several files: all of them or none

A failure at any point leaves the targets as they were (absent or intact). Errors (OSError) are
one line naming the target as given, never the temporary file.
"""
from __future__ import annotations

import os
import tempfile


def _oserror(path: str, exc: OSError) -> OSError:
    return OSError(exc.errno, f"cannot write {path}: {exc.strerror or exc}")


def _write_temp(path: str, write, binary: bool) -> str:
    """Write a fsynced temporary beside path (mode as the target would get); return its name."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OSError(f"cannot write {path}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.splitext(path)[1], dir=folder)
    except OSError as exc:
        raise _oserror(path, exc) from None
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _target_mode(path))  # mkstemp makes 0600; a written file gets the usual mode
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, OSError) and getattr(exc, "filename", None) in (tmp, None) and exc.strerror:
            raise _oserror(path, exc) from None
        raise
    return tmp


def atomic_write(path, write, binary: bool = False) -> None:
    """Call write(f) on a temporary file beside `path`, fsync it, then rename it onto `path`."""
    atomic_write_many([(path, write, binary)])


def atomic_write_many(items) -> None:
    """Write several files all or nothing: items are (path, write, binary). Every temporary is
    written first; then each is renamed onto its target, and if one rename fails the targets
    already replaced are put back (from hard links made before) and the new ones removed."""
    items = [(os.fspath(p), w, b) for p, w, b in items]
    temps: list[str] = []
    backups: list[tuple[str, str | None]] = []  # (target, its old content's link, or None if absent)
    try:
        for path, write, binary in items:
            temps.append(_write_temp(path, write, binary))
        if len(items) > 1:
            for path, _, _ in items:
                backups.append((path, _backup(path)))
        for i, (path, _, _) in enumerate(items):
            try:
                os.replace(temps[i], path)
            except OSError as exc:
                raise _oserror(path, exc) from None
            temps[i] = ""  # renamed: nothing to remove
        done = True
    except BaseException:
        done = False
        for tmp in temps:
            _remove(tmp)
        _restore(items, backups, temps)
        raise
    finally:
        for _, b in backups:
            if b and done:
                _remove(b)


def _backup(path: str) -> str | None:
    if not os.path.lexists(path):
        return None
    folder = os.path.dirname(os.path.abspath(path))
    fd, link = tempfile.mkstemp(prefix=".bak-", dir=folder)
    os.close(fd)
    os.unlink(link)
    try:
        os.link(path, link)
    except OSError as exc:
        raise _oserror(path, exc) from None
    return link


def _restore(items, backups, temps) -> None:
    """After a failed rename: targets already replaced get their old content (or are removed)."""
    replaced = [p for (p, _, _), t in zip(items, temps) if t == ""]
    old = dict(backups)
    for path in replaced:
        b = old.get(path)
        try:
            if b:
                os.replace(b, path)
            else:
                os.unlink(path)
        except OSError:
            pass
    for b in old.values():
        if b:
            _remove(b)


def _remove(path: str) -> None:
    if not path:
        return
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _target_mode(path: str) -> int:
    try:
        return os.stat(path).st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask

"""Putting a finished build at `--out` without ever losing the old manifest or deleting anything of the user's.

Three rules:
- only a folder that is recognisably a uoht manifest (format marker and keys in manifest.json, the tables where
  they belong, nothing else in it) or an empty folder is ever replaced (`check_replaceable`);
- the swap is atomic where the OS allows it (`install`): `--out` holds the complete old or the complete new
  manifest at every instant;
- the hidden folders a killed build leaves beside `--out` (`.NAME.tmp-PID-*`, `.NAME.old-PID-*`) are recovered
  or removed by the next build of the same `--out` (`recover`), once their process is gone.
"""

import ctypes
import errno
import json
import os
import shutil
import sys
import uuid
from collections.abc import Callable
from pathlib import Path

from uoht_data.errors import ManifestError
from uoht_data.manifest import schema
from uoht_data.manifest.check import info_problem

OnStep = Callable[[str], None]  # called with the name of each swap step just completed (tests kill the build there)

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2  # linux/fs.h
_TABLES = {schema.SEQUENCES_FILE, schema.REJECTS_FILE, schema.INFO_FILE, schema.FRAMES_DIR}


def temp_path(out: Path) -> Path:
    """A fresh hidden build folder beside `out`, named with this process id (so `recover` can tell it is dead)."""
    return out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _aside_path(out: Path) -> Path:
    return out.parent / f".{out.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def layout_problem(folder: Path) -> str | None:
    """Why `folder` is not a complete uoht manifest folder holding nothing else, or None."""
    info_path = folder / schema.INFO_FILE
    try:
        info = json.loads(info_path.read_bytes())
    except FileNotFoundError:
        return "no manifest.json"
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad JSON or not UTF-8
        return f"manifest.json cannot be read ({type(exc).__name__})"
    problem = info_problem(info)
    if problem:
        return problem
    extra = sorted(set(os.listdir(folder)) - _TABLES)
    if extra:
        return f"it holds files that are not part of a manifest: {', '.join(extra[:3])}"
    for name in (schema.SEQUENCES_FILE, schema.REJECTS_FILE):
        if not (folder / name).is_file():
            return f"{name} is missing"
    frames = folder / schema.FRAMES_DIR
    expected = {schema.frames_file(name).split("/")[1] for name in info["sources"]}
    present = set(os.listdir(frames)) if frames.is_dir() and not frames.is_symlink() else None
    if present != expected:
        return f"{schema.FRAMES_DIR}/ does not hold exactly one partition per source"
    for name in info["sources"]:
        partition = folder / schema.frames_file(name)
        if os.listdir(partition.parent) != [partition.name] or not partition.is_file():
            return f"{schema.frames_file(name)} is missing or not alone in its folder"
    return None


def check_replaceable(out: Path) -> None:
    """Refuse (`ManifestError`) an `out` that exists and is neither an empty folder nor a uoht manifest."""
    if out.is_symlink():
        raise ManifestError("output is a symbolic link; refusing to replace it (give the real folder)", out)
    if not out.exists():
        return
    if not out.is_dir():
        raise ManifestError("output exists and is not a folder; refusing to replace it", out)
    if not os.listdir(out):
        return
    problem = layout_problem(out)
    if problem:
        raise ManifestError(f"output exists and is not a uoht manifest ({problem}); refusing to replace it", out)


def recover(out: Path) -> list[str]:
    """Clean up after builds of `out` that were killed; returns one line per action taken.

    A dead build's temporary folder is removed (it holds a partial new build, or the old manifest after an
    exchange). A dead build's moved-aside old manifest is moved back when `out` is missing (killed between the two
    renames of the fallback swap), else removed (the new manifest is in place).
    """
    if not out.parent.is_dir():
        return []
    actions: list[str] = []
    for folder in sorted(_dead(out, "tmp")):
        shutil.rmtree(folder, ignore_errors=True)
        actions.append(f"removed {folder.name} left by a killed build")
    aside = sorted(_dead(out, "old"), key=lambda p: p.stat().st_mtime, reverse=True)
    if aside and not out.exists() and not out.is_symlink() and layout_problem(aside[0]) is None:
        os.rename(aside[0], out)
        actions.append(f"restored {out.name} from {aside[0].name} left by a killed build")
        aside = aside[1:]
    for folder in aside:
        shutil.rmtree(folder, ignore_errors=True)
        actions.append(f"removed {folder.name} left by a killed build")
    return actions


def _dead(out: Path, tag: str) -> list[Path]:
    """Hidden `.NAME.<tag>-PID-HEX` folders beside `out` whose process no longer runs."""
    prefix = f".{out.name}.{tag}-"  # matched as a plain prefix: a name may hold glob characters
    found = []
    for name in os.listdir(out.parent):
        pid, _, rest = name[len(prefix):].partition("-")
        folder = out.parent / name
        if name.startswith(prefix) and pid.isdigit() and rest and folder.is_dir() and not folder.is_symlink() \
                and not _alive(int(pid)):
            found.append(folder)
    return found


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (Linux renameat2 with RENAME_EXCHANGE).

    Python's `os` has no binding for renameat2, so it is called through ctypes (glibc >= 2.28 exports it). Returns
    False, having changed nothing, where the OS, the C library or the file system does not support it.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def install(tmp: Path, out: Path, use_exchange: bool = True, on_step: OnStep | None = None) -> None:
    """Move the finished build `tmp` to `out`; an earlier manifest there is removed only once the new one is in.

    With `use_exchange` (and OS support) `out` is never missing: the two folders are swapped atomically, then the
    old manifest (now at `tmp`) is removed. Otherwise the old one is renamed aside, the new one renamed in, and
    the old one removed; a kill between the two renames leaves `out` missing for that instant, and `recover`
    moves the old manifest back at the next build.
    """
    step = on_step or (lambda _: None)
    if not out.exists():
        os.replace(tmp, out)  # also replaces an empty folder
        step("moved-in")
        return
    if use_exchange and exchange(tmp, out):
        step("exchanged")
        shutil.rmtree(tmp)
        step("old-removed")
        return
    aside = _aside_path(out)
    os.rename(out, aside)
    step("moved-aside")
    os.rename(tmp, out)
    step("moved-in")
    shutil.rmtree(aside)
    step("old-removed")


__all__ = ["OnStep", "check_replaceable", "exchange", "install", "layout_problem", "recover",
           "temp_path"]

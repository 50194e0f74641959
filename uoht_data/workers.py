"""DataLoader worker processes under a long TMPDIR: keep multiprocessing's socket folder on a short path.

torch hands tensors from workers to the main process through Unix sockets that multiprocessing creates in its temp
folder (`multiprocessing.util.get_temp_dir()`, under TMPDIR). A socket path longer than AF_UNIX allows (108 bytes on
Linux) makes every worker die with `OSError: AF_UNIX path too long` while the main process waits forever. Python
3.11's multiprocessing does not guard against that (3.13 does), so we pick the folder before any worker starts;
workers inherit it.
"""

import multiprocessing
import multiprocessing.util
import os
import tempfile
from pathlib import Path

from uoht_data.errors import UohtError

_SUN_PATH_MAX = 107  # Linux sun_path is 108 bytes with the terminating NUL
_SOCKET_NAME = 24  # "/listener-XXXXXXXX" (multiprocessing's socket name in its folder), with some room
_FOLDER_NAME = 16  # "/pymp-XXXXXXXX" (its folder below TMPDIR), with some room
_SHORT_BASES = ("/tmp", "/var/tmp", "/dev/shm")


def _fits(folder: str, below: int) -> bool:
    return len(os.fsencode(folder)) + below <= _SUN_PATH_MAX


def ensure_short_socket_dir() -> str:
    """Make sure multiprocessing's temp folder leaves room for a socket name; returns the folder in use.

    Call before a DataLoader with `num_workers > 0` starts its workers. If TMPDIR (or an earlier choice) is too
    long, a `pymp-*` folder is made under the first writable of /tmp, /var/tmp, /dev/shm (and removed at exit, as
    multiprocessing's own); with none of them usable, a `UohtError` names TMPDIR instead of letting workers hang.
    """
    config = multiprocessing.current_process()._config  # multiprocessing keeps its temp folder here, per process
    current = config.get("tempdir")
    if current is not None and _fits(current, _SOCKET_NAME):
        return current
    if current is None and _fits(tempfile.gettempdir(), _FOLDER_NAME + _SOCKET_NAME):
        return multiprocessing.util.get_temp_dir()
    for base in _SHORT_BASES:
        if _fits(base, _FOLDER_NAME + _SOCKET_NAME) and Path(base).is_dir() and os.access(base, os.W_OK | os.X_OK):
            config.pop("tempdir", None)
            saved, tempfile.tempdir = tempfile.tempdir, base
            try:
                return multiprocessing.util.get_temp_dir()  # creates pymp-* under `base`, with its clean-up at exit
            finally:
                tempfile.tempdir = saved
    raise UohtError(f"TMPDIR is {len(os.fsencode(tempfile.gettempdir()))} bytes long, too long for the Unix sockets "
                    f"of DataLoader workers (at most {_SUN_PATH_MAX - _FOLDER_NAME - _SOCKET_NAME}), and none of "
                    f"{', '.join(_SHORT_BASES)} is writable: set TMPDIR to a shorter folder or use num_workers = 0",
                    tempfile.gettempdir())


__all__ = ["ensure_short_socket_dir"]

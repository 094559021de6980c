"""Files that training runs and saved policies write and read: nothing is followed through a link, nothing
is half-written.

:func:`check_output` refuses, before any work, a path that is a symbolic link, a directory, under a file,
or that exists without ``overwrite``; :func:`write_bytes` / :func:`write_json` write through a fresh
temporary file in the same folder (created exclusively, so a planted link is never followed) and rename it
over the target, removing the temporary file on any failure; :func:`read_json` names what it was reading
when a file is not JSON. (Here, below :mod:`train`, because :mod:`agents.policy` saves and loads policy
files with them.)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import secrets
from pathlib import Path
from typing import Any

__all__ = ["check_output", "read_json", "write_bytes", "write_json"]


def check_output(path: str | Path, overwrite: bool = False, what: str = "output") -> Path:
    """``path`` as a ``Path`` if a file can be written there, else ``ValueError`` naming ``what``: not a
    symbolic link (outputs never follow one), not a directory, no file among its parents, and not an
    existing file unless ``overwrite``."""
    p = Path(path)
    if p.is_symlink():
        raise ValueError(f"{what}: {p} is a symbolic link; outputs never follow links (remove it or choose another path)")
    if p.is_dir():
        raise ValueError(f"{what}: {p} is a directory; give a file path")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{what}: cannot write {p}: {parent} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ValueError(f"{what}: cannot write {p}: {parent} is not writable")
            break
    if p.exists() and not overwrite:
        raise ValueError(f"{what}: {p} exists; pass --overwrite to replace it")
    return p


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a fresh temporary file in the same folder (created
    exclusively, never through a link), then renamed over ``path``; a link at ``path`` is refused."""
    path = Path(path)
    if path.is_symlink():
        raise ValueError(f"output: {path} is a symbolic link; outputs never follow links")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON atomically (see :func:`write_bytes`)."""
    return write_bytes(path, (json.dumps(obj, indent=1, default=_jsonable) + "\n").encode())


def read_json(path: str | Path, what: str) -> Any:
    """The JSON document at ``path``, or ``ValueError`` naming ``what`` and the file (``FileNotFoundError``
    if there is none)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{what}: {path} is not readable JSON ({type(e).__name__}: {e})") from None


def _jsonable(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

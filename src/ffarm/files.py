"""Result files: atomic writes (a reader, or a resumed run, never sees a half-written file),
the one JSON encoding every result file of ffarm uses (strict JSON: NaN and infinities as
``null``), the TOML literals of the ``policy.toml`` files ffarm writes, output folders, and the
data folders ffarm ships (:func:`data_dir`).

## Output folders

:func:`claim_folder` is how ``ffarm score``, ``seeds`` and ``tune`` take their ``--out``
(``ffarm train`` takes only the lock: it has its own rule for what a folder may hold):

* **One writer.** The folder's lock file (:data:`LOCK_FILE`, an advisory ``flock``, released
  when the process ends, however it ends) is held for the whole run; a second run on the folder
  is refused naming the holder (command, process id, host, start time) that the lock file holds.
* **Only its own folders.** A command writes into a new or empty folder, or one it made (its
  marker file :data:`MARKER_FILE` names the command): that one it resumes. A folder made by an
  ffarm older than the marker is recognised by the command's own state file (``legacy``, e.g. a
  score's ``results.json``) and adopted. Anything else (a project's folder, another command's)
  is refused naming what it holds, unless ``overwrite``.
* ``overwrite`` removes only the files the command writes (``outputs``) and keeps, and names,
  every other file; the run then starts afresh.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np


class WriteError(OSError):
    """A result file or folder that cannot be written (a read-only or full disk): names the file."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


def data_dir(name: str) -> Path:
    """A data folder shipped with ffarm (``envs`` or ``baselines``).

    A built wheel carries them inside the package (``ffarm/_data``); an editable install or a
    source checkout reads them from the repository's top level.
    """
    packaged = Path(str(resources.files("ffarm"))) / "_data" / name
    if packaged.is_dir():
        return packaged
    checkout = Path(__file__).resolve().parents[2] / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"ffarm's {name}/ folder is missing: looked in {packaged} and {checkout}")


def check_writable(folder: str | Path) -> None:
    """Create ``folder`` (and its parents) and a file in it, then remove the file; :class:`WriteError` if that fails."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=folder, prefix=".write-check.")
        os.close(fd)
        os.unlink(name)
    except OSError as err:
        raise WriteError(err.errno, err.strerror or str(err), str(folder)) from None


def atomic_write(path: str | Path, data: bytes | str | Callable[[Path], None]) -> None:
    """Write ``path`` through a temporary file in the same folder, then rename it over ``path``.

    ``data`` is the content (``bytes`` or ``str``, UTF-8) or a function that writes a given
    path (e.g. ``lambda tmp: fig.savefig(tmp, format="png")``, or a model's ``save``); the
    temporary name keeps ``path``'s suffix for writers that look at it. Missing parent folders
    are created; on any error the temporary file is removed and ``path`` is left as it was; an
    ``OSError`` (a read-only or full disk) is raised as :class:`WriteError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
        os.close(fd)
    except OSError as err:
        raise WriteError(err.errno, err.strerror or str(err), str(path)) from None
    tmp = Path(name)
    try:
        if callable(data):
            data(tmp)
        else:
            tmp.write_bytes(data.encode() if isinstance(data, str) else data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and not isinstance(err, WriteError):
            raise WriteError(err.errno, err.strerror or str(err), str(path)) from None
        raise


# Untyped objects at a boundary, named for what they hold (the typed results are ffarm.scoring.records):
Json = dict[str, Any]  # a JSON object or TOML table as read from a file or about to be written; checked where read
Kwargs = dict[str, Any]  # keyword arguments passed on to what checks them (EnvConfig, an SB3 algorithm, a wrapper)


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and lists, paths as strings,
    and NaN or infinite floats as ``None`` (strict JSON has no NaN). Other types raise
    ``TypeError``: a result file never holds a ``repr``."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to a JSON result file")


def json_bytes(data: Any, sort_keys: bool = False) -> bytes:
    """``data`` as strict, indented JSON (see :func:`jsonable`), UTF-8, with a final newline."""
    return (json.dumps(jsonable(data), indent=1, allow_nan=False, sort_keys=sort_keys) + "\n").encode()


def toml_value(value: Any) -> str:
    """A TOML literal of a boolean, number, string, list or inline table.

    Hand-written: ``tomllib`` only reads, and the files ffarm writes (``policy.toml``, ``--set``
    values) hold only these; a writer package (tomli-w) would be a dependency for ten lines.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)  # the shortest text that reads back as the same float
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }" if value else "{}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


MARKER_FILE, LOCK_FILE = ".ffarm-out.json", ".ffarm.lock"  # in every output folder: who made it, who writes it now
BOOKKEEPING = (MARKER_FILE, LOCK_FILE)


class FolderError(ValueError):
    """An output folder a command may not write now: another run holds it, or ffarm did not make it."""


def listing(names: Sequence[str], limit: int = 6) -> str:
    """``names`` joined by commas, the first ``limit`` of them and how many more."""
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


@contextmanager
def lock_folder(out: Path, command: str) -> Iterator[None]:
    """Create ``out`` and hold its lock for the ``with`` block (module docstring); :class:`FolderError`
    naming the holder when another process holds it, or when ``out`` cannot be created or written."""
    if out.exists() and not out.is_dir():
        raise FolderError(f"--out {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        handle = open(out / LOCK_FILE, "a+")  # noqa: SIM115  (closed by the with below); not "w": that would erase the holder's line before we know it holds
    except OSError as err:
        raise FolderError(f"--out {out} cannot be written: {err.strerror or err}") from None
    with handle:
        fcntl: ModuleType | None
        try:
            import fcntl
        except ImportError:  # no advisory locks (Windows): one run per folder is then the user's care
            fcntl = None
        if fcntl is not None:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "another ffarm command"
                raise FolderError(
                    f"--out {out}: {holder} is writing to this folder; wait for it to end, or give another --out"
                ) from None
        handle.seek(0)
        handle.truncate()
        started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        handle.write(f"{command} (process {os.getpid()} on {socket.gethostname()}, since {started})\n")
        handle.flush()
        yield


def folder_maker(out: Path) -> str | None:
    """The command that made ``out``, as its marker file says; ``None`` without a (readable) marker."""
    try:
        made_by = json.loads((out / MARKER_FILE).read_text()).get("made_by")
    except (OSError, ValueError, AttributeError):
        return None
    return made_by if isinstance(made_by, str) else None


@contextmanager
def claim_folder(
    out: str | Path,
    command: str,
    outputs: Sequence[str],
    *,
    overwrite: bool = False,
    legacy: Callable[[Path], bool] = lambda out: False,
    log: Callable[[str], None] = lambda message: None,
) -> Iterator[None]:
    """Hold ``out`` for ``command`` (e.g. ``"ffarm score"``) for the ``with`` block (module docstring).

    ``outputs`` are the names (files or folders) the command writes into ``out``, which
    ``overwrite`` removes; ``legacy(out)`` says whether a folder without a marker was made by an
    earlier ffarm's ``command``. Raises :class:`FolderError` (another run, another maker, a
    folder that cannot be written) and :class:`WriteError` (a file of ``outputs`` that cannot be removed)."""
    out = Path(out)
    with lock_folder(out, command):
        entries = sorted(p.name for p in out.iterdir() if p.name not in BOOKKEEPING)
        maker = folder_maker(out)
        if maker is not None and maker != command:
            raise FolderError(f"--out {out} was made by {maker}, not {command}: give another --out")
        if maker is None and entries and not legacy(out) and not overwrite:
            raise FolderError(
                f"--out {out} is not empty ({listing(entries)}) and {command} did not make it: give a "
                f"new or empty folder, or --overwrite to write into it (which removes only the files "
                f"{command} writes: {listing(list(outputs), 12)})"
            )
        if overwrite:
            removed = [name for name in outputs if _remove(out / name)]
            kept = sorted(p.name for p in out.iterdir() if p.name not in BOOKKEEPING)
            if removed or kept:
                log(
                    f"--overwrite: removed {listing(removed) or 'nothing'} from {out}"
                    + (f"; kept {listing(kept)} (not written by {command})" if kept else "")
                )
        if maker is None:
            atomic_write(out / MARKER_FILE, json_bytes({"made_by": command}))
        yield


def _remove(path: Path) -> bool:
    """Remove the file or folder ``path``; whether there was one."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    except FileNotFoundError:
        return False
    except OSError as err:
        raise WriteError(err.errno, err.strerror or str(err), str(path)) from None
    return True

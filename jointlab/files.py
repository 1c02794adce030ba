"""Files a command reads and writes, checked the same way everywhere.

* ``check_input``: an input exists, is not a folder and can be read (one-line JointlabError
  naming it otherwise).
* ``check_output_dir`` / ``check_output_file``: an output folder (created) or file can be
  written, checked before any work, so that a bad ``--out`` / ``--csv`` costs nothing; a file
  output that is one of the command's inputs is refused.
* ``atomic_write`` / ``atomic_path``: every writer writes a temporary file in the target
  folder and renames it into place, so an interrupted write never leaves a half-written
  file, and never replaces a file the running command read (``guard_inputs``).
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from jointlab.errors import JointlabError

#: (st_dev, st_ino) of the inputs the running command read (None: not guarded)
_INPUTS: set[tuple[int, int]] | None = None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()  # the mode ``open(path, "w")`` would give a new file


def shown_path(path: str | Path, limit: int = 160) -> str:
    """A path for an error message: quoted, its end kept when it is longer than ``limit``."""
    text = str(path)
    if len(text) <= limit:
        return repr(text)
    return repr("..." + text[-limit:])


def _why(e: OSError) -> str:
    return e.strerror or type(e).__name__


@contextlib.contextmanager
def guard_inputs() -> Iterator[None]:
    """While active, every ``check_input`` records its file, and ``atomic_write`` /
    ``atomic_path`` refuse to replace one of them (the CLI runs each command in it)."""
    global _INPUTS
    old, _INPUTS = _INPUTS, set()
    try:
        yield
    finally:
        _INPUTS = old


def _ident(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def is_input(path: str | Path) -> bool:
    """Whether ``path`` is (the same file as) an input of the running command."""
    ident = _ident(Path(path))
    return _INPUTS is not None and ident is not None and ident in _INPUTS


def check_input(path: str | Path, what: str = "input file") -> Path:
    """``path`` as a Path, after checking that it exists, is not a folder and can be read;
    else a one-line JointlabError naming it (``what``: e.g. ``log file``, ``--key-file``)."""
    p = Path(path)
    name = shown_path(p)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise JointlabError(f"{what} {name} does not exist") from None
    except OSError as e:
        raise JointlabError(f"{what} {name} cannot be read ({_why(e)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise JointlabError(f"{what} {name} is a folder, not a file")
    try:
        with p.open("rb") as f:
            if stat.S_ISREG(st.st_mode):
                f.read(1)  # an unreadable file (EIO, ...) fails here, not mid-work
    except OSError as e:
        raise JointlabError(f"{what} {name} cannot be read ({_why(e)})") from None
    if _INPUTS is not None:
        _INPUTS.add((st.st_dev, st.st_ino))
    return p


def read_error(path: str | Path, e: Exception, what: str = "") -> JointlabError:
    """A one-line error for a failure while reading ``path`` (not UTF-8, an I/O error)."""
    name = shown_path(Path(path).name)
    lead = f"{what} {name}" if what else name
    if isinstance(e, UnicodeDecodeError):
        byte = e.object[e.start:e.start + 1].hex() if e.object else "?"
        return JointlabError(f"{lead}: not UTF-8 text (byte 0x{byte}); save it as UTF-8")
    if isinstance(e, OSError):
        return JointlabError(f"{lead} cannot be read ({_why(e)})")
    return JointlabError(f"{lead}: {e}")


def read_json(path: str | Path, what: str, encoding: str = "utf-8") -> Any:
    """The JSON document of the file ``path`` (a ``what``: "gains file", ...); unreadable,
    not ``encoding`` text or not JSON: a one-line JointlabError naming the file."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding=encoding))
    except (OSError, UnicodeDecodeError) as e:
        raise read_error(p, e, what) from None
    except json.JSONDecodeError as e:
        raise JointlabError(f"{what} {shown_path(p.name)}: not JSON ({e.msg}, line "
                            f"{e.lineno})") from None
    except RecursionError:
        raise JointlabError(f"{what} {shown_path(p.name)}: nested too deeply to be a "
                            f"{what}") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise JointlabError(f"{what} {shown_path(p.name)}: not readable JSON "
                            f"({str(e)[:120]})") from None


def _probe(folder: Path, flag: str, label: str) -> None:
    """Create and remove a file in ``folder``: it can be written (root, read-only mounts and
    /proc included)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".jointlab-probe-")
    except OSError as e:
        raise JointlabError(f"{flag} {label}: cannot write in {shown_path(folder)} "
                            f"({_why(e)})") from None
    os.close(fd)
    os.unlink(tmp)


def _existing_parent(p: Path) -> Path:
    a = p
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def _writable_folder(folder: Path, flag: str, name: str, which: str) -> None:
    """``folder`` (the output ``name`` itself, or with ``which`` = ": its folder" the one it
    goes in) created if missing and written to once; else a one-line JointlabError naming
    ``flag``: the nearest existing ancestor is a file, it cannot be created, or not written."""
    a = _existing_parent(folder)
    if not a.is_dir():
        raise JointlabError(f"{flag} {name}: {shown_path(a)} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JointlabError(f"{flag} {name}{which} cannot be created ({_why(e)})") from None
    _probe(folder, flag, name)


def check_output_dir(path: str | Path, flag: str = "--out") -> Path:
    """Make sure ``path`` is a folder this process can write in (created, with its parents,
    if missing): the check before any work. A one-line JointlabError naming ``flag`` if not
    (a path under a file, an existing file, a read-only or virtual file system)."""
    p = Path(path)
    name = shown_path(p)
    if p.exists() and not p.is_dir():
        raise JointlabError(f"{flag} {name} exists and is not a folder")
    _writable_folder(p, flag, name, "")
    return p


def check_output_file(path: str | Path, flag: str, inputs: Iterable[str | Path] = ()
                      ) -> Path:
    """Make sure the file ``path`` can be written (its folder created if missing) and is
    none of ``inputs`` (nor an input the running command read): the check before any work."""
    p = Path(path)
    name = shown_path(p)
    if p.is_dir():
        raise JointlabError(f"{flag} {name} is a folder; give a file name")
    mine = _ident(p)
    if mine is not None and (is_input(p) or any(_ident(Path(i)) == mine for i in inputs)):
        raise JointlabError(f"{flag} {name} is this command's input; writing it would "
                            "replace it: choose another file")
    _writable_folder(p.parent, flag, name, ": its folder")
    return p


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder (same suffix) to write to; renamed to ``path``
    when the block ends without an error, removed otherwise. Refuses to replace an input of
    the running command (``guard_inputs``)."""
    p = Path(path)
    if is_input(p):
        raise JointlabError(f"refusing to write {shown_path(p)}: it is this command's input")
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=f".tmp{p.suffix}")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, _MODE)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", encoding: str | None = "utf-8",
                 newline: str | None = None) -> Iterator[IO[Any]]:
    """``open(path, mode)`` that writes a temporary file in the same folder and renames it
    into place at the end (see ``atomic_path``)."""
    if "b" in mode:
        encoding = None
    with atomic_path(path) as tmp, tmp.open(mode, encoding=encoding, newline=newline) as f:
        yield f


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_write(path) as f:
        f.write(text)
    return Path(path)


__all__ = ["atomic_path", "atomic_write", "check_input", "check_output_dir", "read_json",
           "check_output_file", "guard_inputs", "is_input", "read_error", "shown_path",
           "write_text"]

"""Shared readers and checks for what users hand the testbed: TOML files, npz archives, output paths.

Every reader here turns any failure into a one-line :class:`~testbed.errors.UserError` (or the
caller's subclass) naming the file and the reason, so that no command shows a traceback for bad
input, and every output check runs *before* the work whose result it would lose:

- :func:`parse_toml` / :func:`read_toml`: TOML text or file -> dict (bad bytes, bad TOML, nesting
  too deep for the parser).
- :func:`npz_problem`: why a file is not an npz archive at all (checked before ``np.load``, which
  would otherwise try to unpickle a non-zip file and talk about ``allow_pickle``).
- :func:`make_output_dir`: create an output folder or say why it cannot be created;
  :func:`check_output_dir`: the same check without leaving the folder behind.
- :func:`check_writable_file`: that a result file (``--json``) can be written, before a long run.
- :func:`check_listen_host`: that a server can listen on ``--host`` (an address of this machine),
  before a server thread is started that would otherwise give up without telling anyone.
"""

from __future__ import annotations

import os
import re
import socket
import tempfile
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from testbed.errors import UserError

__all__ = ["parse_toml", "read_toml", "npz_problem", "make_output_dir", "check_output_dir", "check_writable_file", "check_listen_host"]

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or an empty archive


def parse_toml(text: str) -> tuple[dict, str | None, str]:
    """TOML ``text`` -> ``(data, None, "")``, or ``({}, field, reason)`` where it cannot be read:
    ``field`` is ``"line L, column C"`` (or ``"<toml>"``) and ``reason`` one line."""
    try:
        return tomllib.loads(text), None, ""
    except tomllib.TOMLDecodeError as err:
        message = str(err)
        where = re.search(r"\(at line (\d+), column (\d+)\)", message)
        field = f"line {where.group(1)}, column {where.group(2)}" if where else "<toml>"
        message = re.sub(r"\s*\(at (line \d+, column \d+|end of document)\)", "", message)
        return {}, field, f"invalid TOML: {message}"
    except RecursionError:  # the parser recurses per nesting level: arrays nested thousands deep
        return {}, "<toml>", "invalid TOML: arrays or tables nested too deeply"


def read_toml(path: str | Path, what: str = "TOML file") -> dict:
    """The TOML file at ``path`` as a dict; UserError ``PATH: FIELD: REASON`` on any problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise UserError(f"{path}: <file>: not UTF-8 text (byte {err.start}); expected a {what}") from None
    except OSError as err:
        raise UserError(f"{path}: <file>: cannot read: {err.strerror or err}") from None
    data, field, reason = parse_toml(text)
    if field is not None:
        raise UserError(f"{path}: {field}: {reason}")
    return data


def npz_problem(path: str | Path) -> str | None:
    """Why ``path`` is not an npz (zip) archive, or None when it starts like one."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as err:
        return f"cannot read: {err.strerror or err}"
    if head in _ZIP_MAGIC:
        return None
    if not head:
        return "empty file, expected an npz archive"
    return f"not an npz archive (starts with {head!r}, expected a zip file)"


def make_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Create folder ``path`` (and its parents) if needed; UserError naming it when that fails."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{path}: {what} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{path}: cannot create the {what}: {err.strerror or err}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{path}: {what} is not writable")
    return path


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """UserError unless folder ``path`` exists and takes new files, or can be created. Folders made
    for the test are removed again, so a command that fails later leaves nothing behind."""
    path = Path(path)
    made = []
    probe = path
    while not probe.exists() and probe != probe.parent:
        made.append(probe)
        probe = probe.parent
    try:
        make_output_dir(path, what)
        fd, tmp = tempfile.mkstemp(prefix=".write-check.", dir=path)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise UserError(f"{path}: cannot write into the {what}: {err.strerror or err}") from None
    finally:
        for folder in made:  # deepest first
            try:
                folder.rmdir()
            except OSError:
                break
    return path


def check_writable_file(path: str | Path, what: str = "output file") -> Path:
    """UserError unless a file can be written at ``path`` (its folder exists or can be created, and
    accepts a new file). Leaves nothing behind; call it before the work whose result goes there."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: {what} is a folder, expected a file name")
    check_output_dir(path.parent, f"folder of the {what}")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{path}: cannot write the {what}: permission denied")
    return path


def check_listen_host(host: str, flag: str = "--host") -> str:
    """UserError unless a TCP server can bind ``host`` on this machine (tried on a free port, then
    closed). Catches addresses of other machines and names that do not resolve."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError, ValueError) as err:
        raise UserError(f"{flag} {host!r}: cannot resolve this address ({err})") from None
    problem = None
    for family, kind, proto, _, address in infos:
        try:
            with socket.socket(family, kind, proto) as sock:
                sock.bind(address)
            return host
        except OSError as err:
            problem = err.strerror or str(err)
    raise UserError(f"{flag} {host!r}: cannot listen on this address ({problem}); use an address of "
                    f"this machine, e.g. 127.0.0.1 or 0.0.0.0")

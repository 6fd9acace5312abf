"""Files: the one atomic writer and the one safe reader of every file format the suite reads.

Writing: :func:`write_atomic` writes to a uniquely named temporary file beside its target, flushes it to disk
and renames it over the target, so a reader never sees a partial file and two concurrent writers of the same
target never share a temporary file; an interruption (e.g. Ctrl-C) mid-write removes the temporary file and
leaves the previous target untouched. Files are created with mode 0644 unless told otherwise.
:func:`npz_bytes` gives the bytes of an .npz archive that depend on the arrays only (fixed time stamps).

Reading: :func:`read_text`, :func:`load_toml`, :func:`load_json` and :func:`load_npz` treat every file as
untrusted: nothing is executed or unpickled (``allow_pickle=False``), the size is bounded (``MAX_TEXT_BYTES``
for text, ``MAX_NPZ_BYTES`` uncompressed for archives, so a zip bomb is refused before it is inflated), text
must be UTF-8 (a leading byte-order mark is accepted and dropped) without NUL characters, and every problem —
missing, a folder, unreadable, too large, not UTF-8, invalid TOML/JSON, not a zip, a pickled array — raises the
caller's error type (a ``ValueError``) with one line naming the file and the problem.
"""

from __future__ import annotations

import io
import json
import os
import secrets
import sys
import tempfile
import time
import tomllib
import zipfile
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from sharedenv.validation import ConfigError

__all__ = ["write_atomic", "read_text", "load_toml", "load_json", "load_npz", "check_output_path",
           "safe_file_name", "save_with_fallback", "is_explicit_path", "MAX_TEXT_BYTES", "MAX_NPZ_BYTES"]

MAX_TEXT_BYTES = 16 * 2**20
"""Largest TOML / JSON / CSV file read [bytes] (16 MiB; the shipped files are a few kB)."""
MAX_NPZ_BYTES = 2 * 2**30
"""Largest total uncompressed size of an .npz archive read [bytes] (2 GiB ≈ a 200-hour episode log)."""


def write_atomic(path: str | Path, data: str | bytes | Callable[[BinaryIO], None], mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` atomically and return the path (parent folders are created).

    Args:
        path: the target file.
        data: text (written as UTF-8), bytes, or a function that writes into the open binary file
            (e.g. ``lambda fh: np.savez_compressed(fh, **arrays)``).
        mode: the permission bits of the written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary file's name is chosen before it exists, so that a Ctrl-C at any point after (even inside the
    # call that creates it) finds and removes it; O_EXCL: never an existing file (it would be someone else's).
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"
    ours = True
    try:
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
        except FileExistsError:
            ours = False
            raise
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, str):
                fh.write(data.encode("utf-8"))
            elif isinstance(data, bytes):
                fh.write(data)
            else:
                data(fh)
            fh.flush()
            os.fchmod(fh.fileno(), mode)
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:       # e.g. Ctrl-C mid-write: leave no partial file behind
        if ours:
            tmp.unlink(missing_ok=True)
        raise
    return path


_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every member of an .npz that :func:`npz_bytes` writes (the zip format's earliest)."""


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``arrays`` as a compressed .npz (what ``np.savez_compressed`` writes, without pickles), the same bytes for
    the same arrays: every member has the time stamp :data:`_ZIP_EPOCH` instead of the time of writing."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def check_output_path(path: str | Path, what: str = "output file") -> Path:
    """Check that a file can be written at ``path`` before any work is done; raise :class:`ConfigError` if not.

    The path must not be a folder, its parent must be a folder (or creatable) that this user may write into.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: {what} is a folder")
    parent = path.parent
    existing = parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{path}: {what}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{path}: {what}: folder {existing} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise ConfigError(f"{path}: {what} exists and is read-only")
    return path


def save_with_fallback(save: Callable[[Path], Path], path: str | Path) -> Path:
    """``save(path)``; if that fails with an ``OSError`` (disk full, folder removed or made read-only while the
    data was being produced), save under the same name in the temporary folder instead, with a note on stderr,
    so the data is not lost. Returns the path written."""
    path = Path(path)
    try:
        return save(path)
    except OSError as exc:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        fallback = Path(tempfile.gettempdir()) / f"{path.stem}-{stamp}-{os.getpid()}{path.suffix}"
        print(f"cannot write {path} ({exc.strerror or exc}); saving to {fallback} instead", file=sys.stderr)
        return save(fallback)


def is_explicit_path(spec: str | Path) -> bool:
    """Whether a name-or-path argument names a file explicitly: a ``Path``, or a string with a folder separator
    or a file suffix (``./x.toml``, ``runs/pop.toml``, ``pop.toml``). Anything else is a shipped name, so a file
    in the current folder never shadows a shipped scenario or population of the same name."""
    if isinstance(spec, Path):
        return True
    return "/" in spec or os.sep in spec or (os.altsep or "/") in spec or Path(spec).suffix != ""


def safe_file_name(name: str) -> str:
    """An injective mapping of any name to a portable file name.

    Letters, digits, ``-`` and ``.`` (except a leading one) are kept; every other character — ``_`` included — is
    written as ``_`` plus the hex code of each of its UTF-8 bytes (``"D 1"`` → ``D_201``, ``"D_1"`` → ``D_5f1``),
    so two different names never share a file and no name can leave its folder (``..`` → ``_2e.``).
    """
    out = []
    for i, ch in enumerate(name):
        if (ch.isascii() and ch.isalnum()) or ch == "-" or (ch == "." and i > 0):
            out.append(ch)
        else:
            out.extend(f"_{b:02x}" for b in ch.encode("utf-8"))
    return "".join(out) or "_"


def read_text(path: str | Path, error: type[ValueError] = ConfigError, what: str = "file") -> str:
    """The text of a UTF-8 file (BOM dropped), or ``error`` naming the file and the problem."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: file not found")
    if not path.is_file():
        raise error(f"{path}: {what} is not a regular file")
    try:
        size = path.stat().st_size
        if size > MAX_TEXT_BYTES:
            raise error(f"{path}: {what} is {size} bytes; at most {MAX_TEXT_BYTES} are read")
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason})") from None
    if "\x00" in text:
        raise error(f"{path}: holds a NUL character at offset {text.index(chr(0))}")
    return text


def _parse(path: str | Path, error: type[ValueError], fmt: str, parse: Callable[[str], Any],
           decode_error: type[Exception]) -> Any:
    """Parse the text of ``path`` (read by :func:`read_text`); ``error`` names the file and the problem."""
    text = read_text(path, error)
    try:
        return parse(text)
    except decode_error as exc:
        raise error(f"{path}: invalid {fmt}: {exc}") from None
    except RecursionError:
        raise error(f"{path}: invalid {fmt}: nested too deeply") from None


def load_toml(path: str | Path, error: type[ValueError] = ConfigError) -> dict[str, Any]:
    """Parse a TOML file read by :func:`read_text`; ``error`` names the file and the TOML problem."""
    data: dict[str, Any] = _parse(path, error, "TOML", tomllib.loads, tomllib.TOMLDecodeError)
    return data


def load_json(path: str | Path, error: type[ValueError] = ConfigError) -> Any:
    """Parse a JSON file read by :func:`read_text`; ``error`` names the file and the JSON problem."""
    return _parse(path, error, "JSON", json.loads, json.JSONDecodeError)


def load_npz(path: str | Path, error: type[ValueError] = ConfigError,
             what: str = "archive") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the JSON ``meta`` table of an .npz written by the suite (no pickles, bounded size).

    Returns:
        (arrays without ``meta``, meta as a dict).
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: file not found" if not path.exists() else f"{path}: {what} is not a regular file")
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(info.file_size for info in zf.infolist())
        if total > MAX_NPZ_BYTES:
            raise error(f"{path}: {what} inflates to {total} bytes; at most {MAX_NPZ_BYTES} are read")
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError) as exc:
        if isinstance(exc, error):
            raise
        raise error(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})") from None
    raw = arrays.pop("meta", None)
    if raw is None:
        raise error(f"{path}: no 'meta' entry")
    if raw.shape != () or raw.dtype.kind != "U":
        raise error(f"{path}: 'meta' is not a JSON string (shape {raw.shape}, dtype {raw.dtype})")
    try:
        meta = json.loads(str(raw))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise error(f"{path}: not a readable {what}: 'meta' is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise error(f"{path}: 'meta' is a JSON {type(meta).__name__}, expected an object")
    return arrays, meta

"""Secret files the runtime reads and writes (beacon keys, CAN keys, private keys): readable
by their owner only (as ssh refuses a private key others can read), written beside the
target with mode 0600 and moved over it, so a reader sees the old file or the new one,
never a part, and never another's permissions."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any


class KeyFileError(ValueError):
    """A key file that cannot be used; one line naming it and what is wrong."""


def read_owner_only(path: Path | str, what: str) -> bytes:
    """The bytes of a secret file; KeyFileError where it is unreadable or others may read
    it."""
    where = Path(path)
    try:
        mode = where.stat().st_mode
        data = where.read_bytes()
    except OSError as err:
        raise KeyFileError(f"{what} {path}: {err.strerror or err}") from None
    if mode & 0o077:
        raise KeyFileError(f"{what} {path}: permissions {mode & 0o777:04o} let others read "
                           f"these secrets; chmod 600 {path}")
    return data


def read_key_table(path: Path | str, what: str, shape: str) -> dict[str, Any]:
    """The ``[keys]`` table of an owner-only UTF-8 TOML file that holds nothing else;
    ``shape`` says an entry's form in the error (``sender id = hex key``)."""
    data = read_owner_only(path, what)
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise KeyFileError(f"{what} {path}: not UTF-8 text (byte {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise KeyFileError(f"{what} {path}: {err}") from None
    table = raw.get("keys")
    if not isinstance(table, dict) or not table or set(raw) != {"keys"}:
        raise KeyFileError(f"{what} {path}: needs one [keys] table of {shape}, and nothing "
                           "else")
    return table


def write_owner_only(path: Path | str, data: bytes) -> None:
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise

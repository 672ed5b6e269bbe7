"""The pre-shared key of an authenticated link (protocol version 2): from a file or the environment.

A key is never taken from the command line (every local user can read a process's arguments).
It is the content of a file that only its owner can read (``--key-file FILE``), or the value of
the environment variable :data:`KEY_ENV`; in both, trailing whitespace (the newline of an
editor or of ``echo``) is not part of the key, and it must hold at least
:data:`testbed.network.udp.protocol.KEY_MIN` bytes. One way to make one::

    (umask 077; python -c "import secrets; print(secrets.token_hex(32))" > link.key)
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from testbed.errors import BadInput
from testbed.network.udp.protocol import KEY_MIN

__all__ = ["KEY_ENV", "describe_key", "load_key", "new_key"]

KEY_ENV = "TESTBED_UDP_KEY"


def load_key(key_file: Path | None, option: str = "--key-file") -> bytes | None:
    """The link's key: ``key_file``'s content, else :data:`KEY_ENV`'s value, else None.

    Raises:
        BadInput: a key file that is missing, not a regular file, readable by group or others,
            or shorter than ``KEY_MIN`` bytes; a key in the environment that is too short.
    """
    if key_file is not None:
        path = Path(key_file)
        try:
            st = path.stat()
        except OSError as exc:
            raise BadInput(f"{option} {path}: cannot read the key file ({exc.strerror})") from None
        if not stat.S_ISREG(st.st_mode):
            raise BadInput(f"{option} {path}: not a regular file; allowed: a file holding the key")
        if st.st_mode & 0o044:
            raise BadInput(
                f"{option} {path}: readable by group or others (mode {stat.filemode(st.st_mode)});"
                f" allowed: a key file only its owner can read (chmod 600 {path})"
            )
        try:
            key = path.read_bytes().rstrip()
        except OSError as exc:
            raise BadInput(f"{option} {path}: cannot read the key file ({exc.strerror})") from None
        where = f"{option} {path}"
    else:
        value = os.environ.get(KEY_ENV, "")
        if not value:
            return None
        key = value.encode().rstrip()
        where = f"environment variable {KEY_ENV}"
    if len(key) < KEY_MIN:
        raise BadInput(f"{where}: the key has {len(key)} bytes; allowed: at least {KEY_MIN} bytes")
    return key


def new_key() -> str:
    """A fresh random key (64 hexadecimal digits, 256 bits), for one run."""
    return secrets.token_hex(32)


def describe_key(key: bytes | None, insecure: bool) -> str:
    """How the link is protected, for the run's metrics."""
    if key is not None:
        return "hmac-sha256 (protocol version 2)"
    return "none (protocol version 1, --insecure)" if insecure else "none (protocol version 1)"

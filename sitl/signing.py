"""The SITL vehicle's MAVLink 2 signing key (``python -m sitl --signing-key FILE``).

The same file format as the companion's ``link.signing.key_file`` (``companion signing keygen``):
64 hexadecimal digits (whitespace allowed) or 32 raw bytes. With a key the vehicle signs all it
sends and drops every message that is not correctly signed with it (pymavlink's signing; see
:meth:`sitl.autopilot.link.MavlinkEndpoint.enable_signing`), as a provisioned autopilot does.
"""

from __future__ import annotations

from pathlib import Path

KEY_LEN = 32


class SigningKeyError(ValueError):
    """The key file is missing or not a key."""


def load_signing_key(path: Path) -> bytes:
    """The 32-byte key in ``path``; SigningKeyError naming the file and the allowed formats."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"--signing-key {path}: cannot read it: {exc}") from None
    text = b"".join(data.split())
    if len(data) == KEY_LEN and not all(c in b"0123456789abcdefABCDEF" for c in text):
        key = data
    else:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
    if len(key) != KEY_LEN:
        raise SigningKeyError(
            f"--signing-key {path}: not a signing key; allowed: 64 hexadecimal digits or 32 raw "
            "bytes (e.g. from `companion signing keygen --key-file FILE`)"
        )
    if key == bytes(KEY_LEN):
        raise SigningKeyError(f"--signing-key {path}: an all-zero key means no signing; refused")
    return key

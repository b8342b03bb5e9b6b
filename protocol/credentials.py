"""The secured bus's credentials: one Zenoh user per role (protocol/acl.py), generated once.

One file, `role:password` per line for every role of `keys.ROLES`, mode 0600 in a 0700
directory (default ~/.config/handarm/users): the router reads it whole as its usrpwd
dictionary, each process takes its own role's line. Nothing of it is in the repository:
`ensure` writes random passwords at first use; a user may write the file themselves (on
several hosts: each host needs only its processes' lines, and the router the whole file).
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from . import keys

DEFAULT = Path.home() / ".config" / "handarm" / "users"


class CredentialsError(ValueError):
    """A credentials file that cannot be used (the message says why)."""


def ensure(path: Path = DEFAULT) -> Path:
    """The credentials file, created with fresh random passwords if it does not exist."""
    if not path.exists():
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        text = "".join(f"{role}:{secrets.token_urlsafe(24)}\n" for role in keys.ROLES)
        tmp = path.with_name(path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    read(path)  # the checks
    return path


def read(path: Path) -> dict[str, str]:
    """role -> password; CredentialsError if readable by others, malformed or incomplete."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise CredentialsError(f"{path}: no credentials file (`handarm launch --secure` "
                               "creates one)") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CredentialsError(f"{path}: readable by others (mode {stat.S_IMODE(mode):o}): "
                               f"chmod 600 {path}")
    users: dict[str, str] = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise CredentialsError(f"{path}:{n}: expected role:password")
        users[user] = password
    unknown = sorted(set(users) - set(keys.ROLES))
    if unknown:
        raise CredentialsError(f"{path}: unknown role(s) {', '.join(unknown)} (roles: "
                               f"{', '.join(keys.ROLES)})")
    return users


def password(path: Path, role: str) -> str:
    """The password of `role` in the credentials file."""
    users = read(path)
    if role not in users:
        raise CredentialsError(f"{path}: no line for role {role!r}")
    return users[role]

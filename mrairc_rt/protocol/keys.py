"""CURVE key files (ZeroMQ's certificate format, as ``zmq.auth.create_certificates`` writes them) and Z85 keys:
reading with messages that say what is wrong, and writing with a secret file of mode 0600. Used by the daemon
(its secret key and the allow-lists of client keys) and by the clients (their key pair, the daemon's public
key); nothing here opens a socket.

A key pair NAME is two files: ``NAME.key`` (the public key only: give it away) and ``NAME.key_secret`` (public
and secret key: keep it, mode 0600). Keys in them are Z85 text, 40 characters for 32 bytes.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

Z85_ALPHABET = frozenset("0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ.-:+=^!/*?&<>()[]{}@%$#")
PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"


class KeyFileError(ValueError):
    """A key file that is missing, unreadable, or does not hold the key asked for (the message names it)."""


def check_z85_key(key, what: str = "key") -> str:
    """``key`` (str or bytes) as a 40-character Z85 string of a 32-byte CURVE key, else ValueError naming
    ``what``."""
    if isinstance(key, bytes):
        try:
            key = key.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"{what}: not a Z85 key (non-ASCII bytes)") from None
    if not isinstance(key, str):
        raise ValueError(f"{what}: a CURVE key is a 40-character Z85 string, got {type(key).__name__}")
    if len(key) != 40:
        raise ValueError(f"{what}: a CURVE key is a 40-character Z85 string (32 bytes), got {len(key)} characters")
    bad = sorted(set(key) - Z85_ALPHABET)
    if bad:
        raise ValueError(f"{what}: {''.join(bad)!r} not in the Z85 alphabet")
    return key


def _read_lines(path: Path, what: str) -> dict[str, str]:
    try:
        if path.is_dir():
            raise KeyFileError(f"{what}: {path} is a directory, not a key file")
        text = path.read_bytes()
    except FileNotFoundError:
        raise KeyFileError(f"{what}: no such file: {path}") from None
    except PermissionError:
        raise KeyFileError(f"{what}: cannot read {path} (permission denied)") from None
    except OSError as e:
        raise KeyFileError(f"{what}: cannot read {path} ({e})") from None
    if len(text) > 65536:
        raise KeyFileError(f"{what}: {path} is {len(text)} bytes, not a key file")
    out: dict[str, str] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith(b"#") or b"=" not in line:
            continue
        k, v = line.split(b"=", 1)
        k = k.strip().decode("ascii", "replace")
        if k in ("public-key", "secret-key") and k not in out:
            out[k] = v.strip(b" \t'\"").decode("ascii", "replace")
    return out


def read_public_key(path, what: str = "public key file") -> str:
    """The public key (Z85) in ``path`` (a ``.key`` or a ``.key_secret`` file)."""
    p = Path(path).expanduser()
    d = _read_lines(p, what)
    if "public-key" not in d:
        raise KeyFileError(f"{what}: {p} holds no public-key line: not a ZeroMQ key file "
                           f"(make one with `mrairc-rt keys`)")
    try:
        return check_z85_key(d["public-key"], f"{what} {p}")
    except ValueError as e:
        raise KeyFileError(str(e)) from None


def read_key_pair(path, what: str = "secret key file") -> tuple[str, str]:
    """(public, secret) Z85 keys from a ``.key_secret`` file."""
    p = Path(path).expanduser()
    d = _read_lines(p, what)
    if "secret-key" not in d:
        hint = (f" (that is the public half; give {p.name[:-len(PUBLIC_SUFFIX)] + SECRET_SUFFIX})"
                if p.name.endswith(PUBLIC_SUFFIX) else "")
        raise KeyFileError(f"{what}: {p} holds no secret key{hint}")
    if "public-key" not in d:
        raise KeyFileError(f"{what}: {p} holds a secret key but no public-key line")
    try:
        return check_z85_key(d["public-key"], f"{what} {p}"), check_z85_key(d["secret-key"], f"{what} {p}")
    except ValueError as e:
        raise KeyFileError(str(e)) from None


def secret_file_warning(path) -> str | None:
    """A warning when a secret key file can be read by others than its owner (mode beyond 0600), else None."""
    try:
        mode = os.stat(Path(path).expanduser()).st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (f"the secret key file {path} is accessible to others (mode {stat.S_IMODE(mode):04o}); "
                f"chmod 600 it")
    return None


def read_public_dir(path, what: str = "key directory") -> dict[str, str]:
    """``{public key: name}`` of every ``NAME.key`` file in directory ``path`` (the name is the file's stem).
    Other files are ignored; a ``.key`` file that holds no valid key is an error naming it."""
    p = Path(path).expanduser()
    if not p.is_dir():
        raise KeyFileError(f"{what}: {p} is not a directory" if p.exists() else f"{what}: no such directory: {p}")
    out: dict[str, str] = {}
    try:
        names = sorted(os.listdir(p))
    except OSError as e:
        raise KeyFileError(f"{what}: cannot list {p} ({e})") from None
    for n in names:
        if n.endswith(PUBLIC_SUFFIX) and (p / n).is_file():
            out.setdefault(read_public_key(p / n, what), n[:-len(PUBLIC_SUFFIX)])
    return out


def write_key_pair(directory, name: str, overwrite: bool = False) -> tuple[Path, Path, str]:
    """A new key pair ``directory/name.key`` (mode 0644) and ``directory/name.key_secret`` (mode 0600, created
    so: never readable by others, not even for an instant); the directory is created (mode 0700) when missing.
    Returns (public file, secret file, public key). Refuses to overwrite unless ``overwrite``."""
    import zmq  # noqa: PLC0415

    if not name or "/" in name or name.startswith(".") or name != name.strip():
        raise ValueError(f"key name {name!r}: use a plain file name such as 'alice' or 'server'")
    d = Path(directory).expanduser()
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    pub, sec = d / (name + PUBLIC_SUFFIX), d / (name + SECRET_SUFFIX)
    if not overwrite:
        for f in (pub, sec):
            if f.exists():
                raise ValueError(f"{f} exists; refusing to overwrite a key (pass --force to replace it)")
    public, secret = (k.decode("ascii") for k in zmq.curve_keypair())
    banner = "#   ZeroMQ CURVE {} certificate, made by `mrairc-rt keys`\n"
    _write(pub, banner.format("**Public**") + f'metadata\ncurve\n    public-key = "{public}"\n', 0o644)
    _write(sec, banner.format("**Secret**") + "#   THIS FILE IS SECRET: keep it mode 0600, never share it\n"
           + f'metadata\ncurve\n    public-key = "{public}"\n    secret-key = "{secret}"\n', 0o600)
    return pub, sec, public


def _write(path: Path, text: str, mode: int) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)  # whatever the umask
        os.write(fd, text.encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)

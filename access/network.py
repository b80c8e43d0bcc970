"""Token, bind and TLS rules: what the console may serve on, and with what.

- The token (:func:`new_token`, :func:`token_problem`): at least :data:`MIN_TOKEN_CHARS` URL-safe
  characters; :data:`TOKEN_ENV` sets it.
- The bind rule (:func:`bind_problem`): anything but loopback needs a token, since anyone who can
  reach the address could otherwise drive the arm. :func:`is_loopback`, :func:`host_addresses`,
  :func:`exposure` and :func:`url_host` say what an address reaches and how it goes in a URL.
- TLS (:func:`tls_problem`, :func:`tls_context`): a certificate and its key, both or neither,
  checked (readable, matching) before anything slow starts.

Nothing heavy is imported: the CLI checks its flags with these before loading torch and pybullet.
"""

from __future__ import annotations

import ipaddress
import secrets
import socket
import ssl
import string
from pathlib import Path

TOKEN_ENV = "PICK_CONSOLE_TOKEN"
MIN_TOKEN_CHARS = 16
TOKEN_ALPHABET = frozenset(string.ascii_letters + string.digits + "-._~")
"""URL-safe characters (what :func:`secrets.token_urlsafe` draws from, plus '.' and '~')."""
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})


def new_token() -> str:
    """A fresh session token (32 URL-safe characters, 192 bits)."""
    return secrets.token_urlsafe(24)


def token_problem(token: str, source: str) -> str | None:
    """Why ``token`` is not acceptable (None: fine). source: where it came from, for the message."""
    if len(token) < MIN_TOKEN_CHARS:
        return f"{source} must be at least {MIN_TOKEN_CHARS} characters (got {len(token)}); leave it unset to get a random one"
    if not set(token) <= TOKEN_ALPHABET:
        return f"{source} may only hold letters, digits and - . _ ~ (it travels in a URL)"
    return None


def host_addresses(host: str) -> list[str] | None:
    """The IP addresses ``host`` stands for (None: not an address or a resolvable name)."""
    if host in WILDCARD_HOSTS:
        return [host or "0.0.0.0"]
    try:
        return [str(ipaddress.ip_address(host))]
    except ValueError:
        pass
    if len(host) > 253 or not all(part and len(part) <= 63 for part in host.split(".")) or not set(host) <= set(
        string.ascii_letters + string.digits + "-."
    ):
        return None
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError):
        return None
    return sorted({str(info[4][0]) for info in infos})


def is_loopback(host: str) -> bool:
    """True when ``host`` only reaches this machine (127.0.0.0/8, ::1, or a name resolving only to them)."""
    addresses = host_addresses(host)
    if not addresses:
        return False
    try:
        return all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)
    except ValueError:
        return False


def bind_problem(host: str, token: str | None) -> str | None:
    """The bind rule: anything but loopback needs a token. None when serving is allowed."""
    if host_addresses(host) is None:
        return f"--host {host!r} is not an IP address or a name this machine can resolve"
    if token is None and not is_loopback(host):
        return (
            f"refusing to serve on {host} without a token: anyone who can reach that address could drive the arm. "
            "Drop --no-token (a token is generated and printed), or set one with --token / "
            f"{TOKEN_ENV}, or bind 127.0.0.1"
        )
    return None


def port_problem(host: str, port: int) -> str | None:
    """Can ``host:port`` be listened on right now? (checked before the slow start-up)"""
    if port == 0:
        return None
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host or "0.0.0.0", port))
    except OSError as exc:
        return f"cannot listen on {host}:{port}: {exc.strerror or exc}"
    return None


def url_host(host: str) -> str:
    """The host as it goes in a URL (IPv6 in brackets; the wildcard shown as this machine's name)."""
    if host in WILDCARD_HOSTS:
        return socket.gethostname() or "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def exposure(host: str) -> str:
    """Who can reach ``host``, in words."""
    if is_loopback(host):
        return "this machine only"
    if host in WILDCARD_HOSTS:
        return "every network this machine is on"
    return f"the network of {host}"


class EncryptedKeyError(ValueError):
    """The TLS key file is encrypted (the console cannot ask for its passphrase)."""


def tls_problem(certfile: Path | None, keyfile: Path | None) -> str | None:
    """Why ``certfile`` / ``keyfile`` cannot serve HTTPS (None: fine, or neither given)."""
    if certfile is None and keyfile is None:
        return None
    if certfile is None or keyfile is None:
        given, missing = ("--certfile", "--keyfile") if certfile is not None else ("--keyfile", "--certfile")
        return f"{given} needs {missing} too: HTTPS takes a certificate and its private key"
    for flag, path, marker, what in (
        ("--certfile", certfile, b"-----BEGIN CERTIFICATE-----", "a PEM certificate"),
        ("--keyfile", keyfile, b"PRIVATE KEY-----", "a PEM private key"),
    ):
        if path.is_dir():
            return f"{flag} {path} is a directory, not a file"
        try:
            head = path.read_bytes()[:1 << 20]
        except FileNotFoundError:
            return f"{flag} {path}: no such file"
        except OSError as exc:
            return f"{flag} {path} cannot be read: {exc.strerror or exc}"
        if marker not in head:
            return f"{flag} {path} is not {what}"
    try:
        tls_context(certfile, keyfile)
    except EncryptedKeyError:
        return f"--keyfile {keyfile} is encrypted: give the console an unencrypted key (readable by this user only)"
    except ssl.SSLError as exc:
        if "KEY_VALUES_MISMATCH" in str(exc) or getattr(exc, "reason", None) == "KEY_VALUES_MISMATCH":
            return f"--keyfile {keyfile} is not the key of the certificate in --certfile {certfile}"
        return f"cannot serve HTTPS with --certfile {certfile} and --keyfile {keyfile}: {exc}"
    except OSError as exc:
        return f"cannot read --certfile {certfile} / --keyfile {keyfile}: {exc.strerror or exc}"
    return None


def tls_context(certfile: Path, keyfile: Path) -> ssl.SSLContext:
    """A server-side TLS context for the console's listener (TLS 1.2 or newer). Raises ssl.SSLError
    for files that are not a PEM certificate and its matching key, EncryptedKeyError for an
    encrypted key."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.minimum_version = ssl.TLSVersion.TLSv1_2

    def no_password() -> bytes:
        raise EncryptedKeyError(f"{keyfile} is encrypted")

    context.load_cert_chain(certfile, keyfile, password=no_password)
    return context

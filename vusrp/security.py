"""Socket security: loopback-only binds by default, bounded messages, optional CURVE.

* A bind address must be loopback (``127.0.0.0/8``, ``::1``, ``localhost``), an ``ipc://``
  path or ``inproc://``. A wildcard (``*``, or any spelling of an unspecified address that
  libzmq binds as one: ``0.0.0.0``, ``0``, ``0.0.0.00``, ``0x0``, ``::``, ``[::0]``,
  ``[::ffff:0.0.0.0]``, with or without a ``%zone``) is refused unless the caller passes
  ``allow_wildcard=True`` (device arg ``allow_wildcard=1``); any other explicit interface
  address, interface name or host name is taken as the user's deliberate choice.
* A ``tcp://`` port must be 1-65535 (:func:`check_tcp_port`, for binds and, through the devices,
  connects too): libzmq takes it modulo 2**16 and would bind ``:99999`` as port 34463.
* Every receiving socket sets ``ZMQ_MAXMSGSIZE``: a peer that sends a larger message is
  disconnected by libzmq before the bytes reach Python.
* CURVE (``curve=DIR``): the binding end is the CURVE server and authenticates clients
  against the public keys in ``DIR/authorized/`` (a ZAP handler, pyzmq's
  ``ThreadAuthenticator``); the connecting end is the client. ``python -m vusrp keys DIR``
  writes a server and a client key pair and authorises the client (secret keys 0600, a new
  ``DIR`` 0700; existing keys are replaced only with ``--force``).
* An ``ipc://`` bind leaves its socket file behind when the socket closes (libzmq >= 4.2:
  whoever binds cleans up); the endpoints remove it on close (:func:`remove_ipc_file`).
"""

from __future__ import annotations

import ipaddress
import logging
import os
import shutil
import socket
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from .errors import ConfigError, SecurityError

__all__ = ["check_bind_address", "check_tcp_port", "CurveKeys", "create_keys", "is_loopback_address", "remove_ipc_file"]

log = logging.getLogger(__name__)
_IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


def _tcp_host(addr: str) -> str:
    rest = addr.split("://", 1)[1]
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return host.split(";")[-1]  # "src;dst" form: the local side is after the semicolon for connect


def _host_ip(host: str) -> _IPAddress | None:
    """The IP address a numeric *host* stands for, as libzmq reads it; None for a name.

    libzmq resolves a bind address with ``getaddrinfo(AI_NUMERICHOST)`` after dropping any
    ``%zone`` suffix, and glibc reads IPv4 as ``inet_aton`` does, so ``0``, ``0.0``, ``0x0`` and
    ``0.0.0.00`` all mean ``0.0.0.0``; :mod:`ipaddress` alone refuses those short forms. An
    IPv4-mapped IPv6 address (``::ffff:a.b.c.d``) binds the IPv4 one, so it is returned as that.
    """
    host = host.strip("[]").split("%", 1)[0]
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        if ":" in host:
            return None
        try:
            ip = ipaddress.IPv4Address(socket.inet_aton(host))
        except OSError:  # not numeric: an interface or host name
            return None
    if ip.version == 6 and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    return ip


def is_loopback_address(addr: str) -> bool:
    """True when a ZeroMQ endpoint *addr* cannot be reached from another host."""
    scheme = addr.split("://", 1)[0]
    if scheme in ("ipc", "inproc"):
        return True
    host = _tcp_host(addr)
    if host.strip("[]") == "localhost":
        return True
    ip = _host_ip(host)
    return ip is not None and ip.is_loopback


def _is_wildcard(host: str) -> bool:
    """True when binding *host* binds every interface (``*`` or any unspecified address)."""
    if host == "*":
        return True
    ip = _host_ip(host)
    return ip is not None and ip.is_unspecified


def remove_ipc_file(addr: str) -> bool:
    """Remove the socket file of an ``ipc://`` address this process bound; True if one was removed.

    Anything but an ``ipc://`` path to a socket file is left alone (other transports, the
    abstract namespace ``ipc://@name``, a path that is not a socket).
    """
    if not addr.startswith("ipc://"):
        return False
    path = addr[len("ipc://"):]
    if not path or path.startswith("@") or path == "*":
        return False
    try:
        if not stat.S_ISSOCK(os.lstat(path).st_mode):
            return False
        os.unlink(path)
    except FileNotFoundError:
        return False
    except OSError as exc:  # a read-only or foreign directory: the file stays, the close goes on
        log.debug("could not remove the ipc socket file %s: %s", path, exc)
        return False
    return True


def _split_port(part: str) -> tuple[str, str | None]:
    """``(host, port)`` of one ``host:port`` part of a tcp address; port None when there is none."""
    if part.startswith("["):  # IPv6: the port, if any, follows the bracket
        host, _, rest = part.partition("]")
        return host + "]", rest[1:] if rest.startswith(":") else None
    if ":" not in part:
        return part, None
    host, port = part.rsplit(":", 1)
    return host, port


def check_tcp_port(addr: str) -> None:
    """Refuse a ``tcp://`` address whose port is not 1-65535 (other transports pass).

    libzmq reads the port with ``atoi`` into 16 bits, so ``:99999`` binds or connects port
    34463 and ``:5555x`` port 5555, without an error. ``*`` (libzmq's ephemeral port) passes.
    The source part of a ``tcp://source;destination`` connect address is checked too.

    Raises
    ------
    ConfigError
        Naming the address, for a port that is not a decimal number in 1-65535.
    """
    if not addr.startswith("tcp://"):
        return
    for part in addr[len("tcp://"):].split(";"):
        port = _split_port(part)[1]
        if port is None or port == "*":
            continue
        if not (port.isascii() and port.isdigit() and 1 <= int(port) <= 65535):
            raise ConfigError(f"address {addr!r}: port {port!r} must be a number in 1-65535")


def check_bind_address(addr: str, allow_wildcard: bool = False) -> None:
    """Refuse a wildcard bind unless *allow_wildcard*; refuse unknown transports.

    Raises
    ------
    ConfigError
        For a tcp port that is not 1-65535 (:func:`check_tcp_port`).
    SecurityError
        For ``tcp://*:P``, ``tcp://0.0.0.0:P``, ``tcp://[::]:P`` or any other spelling of an
        unspecified address (``tcp://0:P``, ``tcp://0.0.0.00:P``, ``tcp://[::ffff:0.0.0.0]:P``)
        without *allow_wildcard*.
    """
    if "://" not in addr:
        raise SecurityError(f"address {addr!r} has no transport (tcp://, ipc://, inproc://)")
    scheme = addr.split("://", 1)[0]
    if scheme not in ("tcp", "ipc", "inproc"):
        raise SecurityError(f"address {addr!r}: transport {scheme!r} not allowed (tcp, ipc, inproc)")
    if scheme != "tcp":
        return
    check_tcp_port(addr)
    host = _tcp_host(addr)
    if not allow_wildcard and _is_wildcard(host):
        raise SecurityError(
            f"refusing to bind {addr!r} on every interface; bind 127.0.0.1 or pass allow_wildcard=1"
        )
    if not is_loopback_address(addr):
        log.warning("binding %s: reachable from other hosts (consider curve=DIR)", addr)


# what create_keys writes, relative to its directory
_KEY_FILES = ("server.key", "server.key_secret", "client.key", "client.key_secret", "authorized/client.key")


def create_keys(directory: str | Path, force: bool = False) -> Path:
    """Write ``server`` and ``client`` CURVE key pairs into *directory* and authorise the client.

    Returns the directory. Layout: ``server.key``, ``server.key_secret``, ``client.key``,
    ``client.key_secret``, ``authorized/client.key``. The secret key files are readable by
    their owner only (0600), whatever the umask, from the moment they exist: they are written
    in a private (0700) temporary directory inside *directory* and moved into place. A
    directory made here (and ``authorized/``) is 0700; an existing one keeps its mode.

    Parameters
    ----------
    directory : str or Path
        Where the keys go (made if missing).
    force : bool
        Replace keys already there (they are refused otherwise: a key pair replaced by mistake
        locks out every peer that holds the old one).

    Raises
    ------
    ConfigError
        *directory* is an existing file, it already holds keys (without *force*), or it
        cannot be written.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise ConfigError(f"curve key directory {directory} is an existing file, not a directory")
    existing = [name for name in _KEY_FILES if os.path.lexists(directory / name)]
    if existing and not force:
        raise ConfigError(f"{directory} already holds CURVE keys ({', '.join(existing)}); "
                          "pass --force (force=True) to replace them")
    try:
        authorized = directory / "authorized"
        for folder in (directory, authorized):
            if not folder.is_dir():
                folder.mkdir(mode=0o700, parents=True)
                os.chmod(folder, 0o700)  # mkdir's mode is reduced by the umask
        with tempfile.TemporaryDirectory(prefix=".vusrp-keys-", dir=directory) as tmp:  # 0700
            server_public, server_secret = zmq.auth.create_certificates(tmp, "server")
            client_public, client_secret = zmq.auth.create_certificates(tmp, "client")
            for secret in (server_secret, client_secret):
                os.chmod(secret, 0o600)
            for public in (server_public, client_public):
                os.chmod(public, 0o644)
            authorized_copy = Path(tmp) / "authorized-client.key"
            shutil.copyfile(client_public, authorized_copy)
            os.chmod(authorized_copy, 0o644)
            moves = [(server_public, "server.key"), (server_secret, "server.key_secret"),
                     (client_public, "client.key"), (client_secret, "client.key_secret"),
                     (authorized_copy, "authorized/client.key")]
            for source, name in moves:
                os.replace(source, directory / name)
    except OSError as exc:
        raise ConfigError(f"cannot write CURVE keys into {directory}: {exc}") from exc
    return directory


@dataclass
class CurveKeys:
    """CURVE key material loaded from a directory made by ``create_keys``."""

    directory: Path

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        if not self.directory.is_dir():
            raise SecurityError(f"curve key directory {self.directory} does not exist")

    def _load(self, name: str, secret: bool) -> tuple[bytes, bytes | None]:
        path = self.directory / (f"{name}.key_secret" if secret else f"{name}.key")
        if not path.exists():
            raise SecurityError(f"curve key file {path} is missing (python -m vusrp keys {self.directory})")
        public, secret_key = zmq.auth.load_certificate(path)
        return public, secret_key

    def configure_server(self, socket: zmq.Socket) -> ThreadAuthenticator:
        """Make *socket* a CURVE server that only accepts authorised client keys.

        Returns the running authenticator; stop it when the socket closes.
        """
        authorized = self.directory / "authorized"
        if not authorized.is_dir():
            raise SecurityError(f"curve: {authorized} (the authorised client keys) is missing")
        auth = ThreadAuthenticator(socket.context, log=logging.getLogger("vusrp.zap"))
        auth.start()
        auth.configure_curve(domain="*", location=str(authorized))
        public, secret = self._load("server", secret=True)
        socket.curve_publickey = public
        socket.curve_secretkey = secret
        socket.curve_server = True
        return auth

    def configure_client(self, socket: zmq.Socket, name: str = "client") -> None:
        """Make *socket* a CURVE client with key pair *name* that trusts the server key."""
        public, secret = self._load(name, secret=True)
        server_public, _ = self._load("server", secret=False)
        socket.curve_publickey = public
        socket.curve_secretkey = secret
        socket.curve_serverkey = server_public

"""Socket security: loopback-only binds by default, bounded messages, optional CURVE.

* A bind address must be loopback (``127.0.0.0/8``, ``::1``, ``localhost``), an ``ipc://``
  path or ``inproc://``. A wildcard (``*``, or any spelling of an unspecified address that
  libzmq binds as one: ``0.0.0.0``, ``0``, ``0.0.0.00``, ``0x0``, ``::``, ``[::0]``,
  ``[::ffff:0.0.0.0]``; each also in brackets, ``[*]``, and with a ``%zone``, ``*%lo``,
  ``[*%1]``: libzmq drops both before it reads the host) is refused unless the caller passes
  ``allow_wildcard=True`` (device arg ``allow_wildcard=1``); any other explicit interface
  address, interface name or host name is taken as the user's deliberate choice.
* A ``tcp://`` port must be 1-65535 (:func:`check_tcp_port`, for binds and, through the devices,
  connects too): libzmq takes it modulo 2**16 and would bind ``:99999`` as port 34463.
* Every receiving socket sets ``ZMQ_MAXMSGSIZE``: a peer that sends a larger message *part*
  is disconnected by libzmq before the bytes reach Python. libzmq applies the limit per part,
  not per message, and assembles a whole multipart message before it delivers any of it, so a
  peer that can connect can still make a receiver hold many parts of up to the limit each (one
  message of 20 parts of 8 MiB is 160 MiB held by a receiver whose limit is 16 MiB). There is
  no libzmq option that bounds a whole message; the defence against untrusted peers is not
  letting them connect: loopback binds by default, and CURVE (below) for anything else.
* CURVE (``curve=DIR``): the binding end is the CURVE server and authenticates clients
  against the public keys in ``DIR/authorized/`` (a ZAP handler, pyzmq's
  ``ThreadAuthenticator``); the connecting end is the client. ``python -m vusrp keys DIR``
  writes a server and a client key pair and authorises the client (secret keys 0600, a new
  ``DIR`` 0700; existing keys are replaced only with ``--force``). As ssh does, a secret key
  file that its group or others may access, and an ``authorized/`` folder (or a key in it)
  that its group or others may write, are refused (``SecurityError`` naming the file and its
  mode), and so is a key file that holds no valid key. Every key is read and checked before
  the authenticator starts; if anything fails after it started, it is stopped again (a
  running one would make the context's ``term()`` wait for ever).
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
import zmq.utils.z85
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
    host = _bare_host(host)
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
    if _bare_host(host) == "localhost":
        return True
    ip = _host_ip(host)
    return ip is not None and ip.is_loopback


def _bare_host(host: str) -> str:
    """*host* as libzmq resolves it: without surrounding ``[]`` and without a ``%zone`` suffix.

    libzmq drops the brackets and everything from the ``%`` before it compares the host with ``*``
    or parses it as a number, so ``[*]``, ``*%1``, ``*%lo`` and ``[*%1]`` all bind ``*``. (libzmq
    cuts at the last ``%``, this at the first: a host that differs is one libzmq cannot bind.)
    """
    return host.strip("[]").split("%", 1)[0]


def _is_wildcard(host: str) -> bool:
    """True when binding *host* binds every interface (``*`` or any unspecified address, in any
    spelling: bracketed, with a ``%zone``)."""
    if _bare_host(host) == "*":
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
        unspecified address (``tcp://0:P``, ``tcp://0.0.0.00:P``, ``tcp://[::ffff:0.0.0.0]:P``,
        and, as libzmq drops brackets and a ``%zone``, ``tcp://[*]:P``, ``tcp://*%lo:P``,
        ``tcp://[*%1]:P``) without *allow_wildcard*.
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


def _mode_of(path: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError as exc:
        raise SecurityError(f"curve: cannot read {path}: {exc}") from exc


def _check_key(path: Path, key: bytes | None, what: str) -> bytes:
    """*key* (Z85 text, as in a key file) if it is a valid CURVE key; else ``SecurityError`` naming *path*."""
    if key is None:
        raise SecurityError(f"curve key file {path} holds no {what} key")
    if len(key) != 40 or not all(c in _Z85_CHARS for c in key):
        raise SecurityError(f"curve key file {path}: its {what} key is not a 40-character Z85 CURVE key")
    return key


_Z85_CHARS = frozenset(zmq.utils.z85.Z85CHARS)
# as ssh: a secret key with any group/other bits, a trusted folder or key writable by group/other
_SECRET_MODE_BITS = stat.S_IRWXG | stat.S_IRWXO
_TRUSTED_WRITE_BITS = stat.S_IWGRP | stat.S_IWOTH


@dataclass
class CurveKeys:
    """CURVE key material loaded from a directory made by ``create_keys``.

    The files are read when a socket is configured (``configure_server``, ``configure_client``),
    and each is checked then: a secret key file must not be accessible by its group or others
    (0600, as ``create_keys`` writes it), ``authorized/`` and the public keys in it must not be
    writable by them, and every key file must hold a valid key. Each failure raises
    ``SecurityError`` naming the file (and, for a mode, the mode and the ``chmod`` that fixes it).
    """

    directory: Path

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        if not self.directory.is_dir():
            raise SecurityError(f"curve key directory {self.directory} does not exist")

    def _read(self, path: Path) -> tuple[bytes, bytes | None]:
        try:
            return zmq.auth.load_certificate(path)
        except (OSError, ValueError, UnicodeDecodeError) as exc:  # ValueError: "No public key found"
            raise SecurityError(f"curve key file {path} cannot be read as a CURVE key: {exc}") from exc

    def _load(self, name: str, secret: bool) -> tuple[bytes, bytes | None]:
        path = self.directory / (f"{name}.key_secret" if secret else f"{name}.key")
        if not path.exists():
            raise SecurityError(f"curve key file {path} is missing (python -m vusrp keys {self.directory})")
        if secret:
            mode = _mode_of(path)
            if mode & _SECRET_MODE_BITS:
                raise SecurityError(f"curve secret key file {path} has mode {mode:04o}: its group or others "
                                    f"may access it; refusing it (chmod 600 {path})")
        public, secret_key = self._read(path)
        _check_key(path, public, "public")
        if secret:
            _check_key(path, secret_key, "secret")
        return public, secret_key

    def _authorized(self) -> Path:
        """``authorized/``, checked: a folder nobody but its owner may write, of valid public keys only."""
        authorized = self.directory / "authorized"
        if not authorized.is_dir():
            raise SecurityError(f"curve: {authorized} (the authorised client keys) is missing")
        mode = _mode_of(authorized)
        if mode & _TRUSTED_WRITE_BITS:
            raise SecurityError(f"curve: {authorized} (the authorised client keys) has mode {mode:04o}: its group "
                                f"or others may add keys to it; refusing it (chmod go-w {authorized})")
        for path in sorted(authorized.glob("*.key")):  # what pyzmq's authenticator loads
            mode = _mode_of(path)
            if mode & _TRUSTED_WRITE_BITS:
                raise SecurityError(f"curve: authorised key {path} has mode {mode:04o}: its group or others may "
                                    f"replace the key; refusing it (chmod go-w {path})")
            _check_key(path, self._read(path)[0], "public")
        return authorized

    def configure_server(self, socket: zmq.Socket) -> ThreadAuthenticator:
        """Make *socket* a CURVE server that only accepts authorised client keys.

        Returns the running authenticator; stop it when the socket closes. Every key is read and
        checked before the authenticator starts, and it is stopped again if anything fails after
        (a running authenticator holds a socket of the context: ``term()`` would wait for ever).

        Raises
        ------
        SecurityError
            Naming the file: a missing, unreadable or invalid key file, a secret key file its
            group or others may access, an ``authorized/`` folder or key they may write.
        """
        authorized = self._authorized()
        public, secret = self._load("server", secret=True)
        auth = ThreadAuthenticator(socket.context, log=logging.getLogger("vusrp.zap"))
        try:
            auth.start()
            auth.configure_curve(domain="*", location=str(authorized))
            socket.curve_publickey = public
            socket.curve_secretkey = secret
            socket.curve_server = True
        except BaseException:
            auth.stop()
            raise
        return auth

    def configure_client(self, socket: zmq.Socket, name: str = "client") -> None:
        """Make *socket* a CURVE client with key pair *name* that trusts the server key.

        Raises
        ------
        SecurityError
            As ``configure_server``, for the client's secret key file and the server's public one.
        """
        public, secret = self._load(name, secret=True)
        server_public, _ = self._load("server", secret=False)
        socket.curve_publickey = public
        socket.curve_secretkey = secret
        socket.curve_serverkey = server_public

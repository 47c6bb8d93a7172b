"""Where the Foxglove bridge listens: defaults, the bind check and the command-line options.

ROS-free and cheap to import (the ``flexarm`` parser and the run script use it before any
node exists); the node itself is :mod:`flex_foxglove.bridge`.

``python -m flex_foxglove.options HOST PORT`` checks that a server could listen
there: exit 0 and nothing printed, or one line ``error: ...`` on stderr and exit 2 (the run
script's check).
"""

from __future__ import annotations

import argparse
import errno
import socket
import sys

from flex_msgs_util.params import ConfigError

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "SUBPROTOCOL", "add_foxglove_options",
           "check_endpoint", "checked", "port_arg"]

#: Port and address of ``--foxglove`` without a value, and of the node's parameters.
DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: The WebSocket subprotocol the SDK's server speaks.
SUBPROTOCOL = "foxglove.sdk.v1"


def _reason(exc) -> str:
    return " ".join(str(getattr(exc, "strerror", None) or exc).split())


def check_endpoint(host: str, port: int, *, port_field: str = "port",
                   host_field: str = "host") -> None:
    """Check that a TCP server can listen on ``host:port`` (bind a socket, then close it).

    Parameters
    ----------
    host : str
        Address or name of this machine.
    port : int
        0..65535 (0: any free port).
    port_field, host_field : str
        How the message names the two values (e.g. ``--foxglove``, ``--foxglove-host``).

    Raises
    ------
    flex_msgs_util.params.ConfigError
        One line naming the field, the value and what is expected: a port out of range or
        in use, a host that does not resolve or is not an address of this machine.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"{port_field}: expected a TCP port 0..65535, got {port!r}")
    if not isinstance(host, str) or not host.strip():
        raise ConfigError(f"{host_field}: expected an address of this machine (e.g. "
                          f"127.0.0.1), got {host!r}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"{host_field}: cannot resolve {host!r} ({_reason(exc)}); expected "
                          "an address of this machine, e.g. 127.0.0.1 or 0.0.0.0") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the SDK's listener
        try:
            s.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ConfigError(f"{port_field}: port {port} on {host} is in use; expected a "
                                  "free TCP port (is another bridge or server running?)"
                                  ) from None
            if exc.errno == errno.EACCES:
                raise ConfigError(f"{port_field}: port {port} needs privileges; expected a "
                                  "port >= 1024") from None
            raise ConfigError(f"{host_field}: cannot listen on {host!r} ({_reason(exc)}); "
                              "expected an address of this machine, e.g. 127.0.0.1 or "
                              "0.0.0.0") from None


def port_arg(text: str) -> int:
    """argparse type: a TCP port 0..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}"
                                         ) from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}")
    return value


def add_foxglove_options(p: argparse.ArgumentParser, what: str) -> None:
    """``--foxglove [PORT]`` and ``--foxglove-host HOST`` on a command's parser."""
    p.add_argument("--foxglove", type=port_arg, nargs="?", const=DEFAULT_PORT, default=None,
                   metavar="PORT",
                   help=f"also serve {what} to Foxglove over WebSocket on PORT (without a "
                        f"value {DEFAULT_PORT}; 0 = any free port), layout "
                        "src/flex_foxglove/config/foxglove_layout.json")
    p.add_argument("--foxglove-host", default=None, metavar="HOST",
                   help=f"address the Foxglove server listens on (default {DEFAULT_HOST}; "
                        "0.0.0.0 lets other machines watch)")


def checked(args) -> tuple[int, str] | None:
    """``(port, host)`` of parsed ``--foxglove``/``--foxglove-host`` after
    :func:`check_endpoint`, or None without ``--foxglove``.

    Raises
    ------
    flex_msgs_util.params.ConfigError
        A port in use, a host that cannot be bound, or ``--foxglove-host`` alone.
    """
    port, host = getattr(args, "foxglove", None), getattr(args, "foxglove_host", None)
    if port is None:
        if host is not None:
            raise ConfigError(f"--foxglove-host: given as {host!r} without --foxglove; "
                              "expected --foxglove [PORT] too")
        return None
    host = DEFAULT_HOST if host is None else host
    check_endpoint(host, port, port_field="--foxglove", host_field="--foxglove-host")
    return port, host


def main(argv=None) -> int:
    """``python -m flex_foxglove.options HOST PORT`` (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if len(argv) != 2:
            raise ConfigError("usage: python -m flex_foxglove.options HOST PORT")
        try:
            port = int(argv[1])
        except ValueError:
            raise ConfigError(f"--foxglove: expected a TCP port 0..65535, got {argv[1]!r}"
                              ) from None
        check_endpoint(argv[0], port, port_field="--foxglove", host_field="--foxglove-host")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

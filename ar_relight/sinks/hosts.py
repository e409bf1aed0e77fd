"""Which addresses a server may listen on, checked without the network: a literal address of
this machine, every interface, or a name the hosts file gives an address."""

import errno
import ipaddress
import os
import socket
from pathlib import Path

from ar_relight.core.errors import ParameterError

HOSTS_FILE = Path("/etc/hosts")
_ALL_INTERFACES = ("", "0.0.0.0", "::")


def hosts_file_addresses(name):
    """The addresses ``name`` has in the hosts file (no network), lower-case match; localhost
    is 127.0.0.1 even without one."""
    found = []
    try:
        lines = HOSTS_FILE.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines:
        fields = line.split("#", 1)[0].split()
        if len(fields) >= 2 and name.lower() in (f.lower() for f in fields[1:]):
            found.append(fields[0])
    if not found and name.lower() == "localhost":
        found = ["127.0.0.1"]
    return [a for a in found if as_literal(a) is not None]


def as_literal(text):
    """``text`` as an IPv4 or IPv6 address (brackets and a zone allowed), else None."""
    try:
        return str(ipaddress.ip_address(text.strip().removeprefix("[").removesuffix("]")))
    except ValueError:
        return None


def bindable(address):
    """The reason ``address`` cannot be listened on here (not one of this machine's, no IPv6),
    or None. Binds port 0 and closes: no port is taken."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((address, 0))
    except OSError as e:
        if e.errno == errno.EADDRNOTAVAIL:
            return "it is not an address of this machine"
        return os.strerror(e.errno).lower() if e.errno else str(e)
    return None


def check_host(host, what="host"):
    """The addresses the viewer would listen on for ``host``, checked at once: a list of
    literal addresses; raises ``ParameterError(what)`` quoting the value.

    Accepted: a literal IPv4 or IPv6 address of this machine (``[::1]`` as well), ``""``,
    ``0.0.0.0`` or ``::`` for every interface, and names the hosts file gives an address
    (``localhost`` always). *Decision*: other names are refused rather than looked up,
    because a DNS lookup can hang for many seconds on a machine without the network; give
    the address instead. Each address is bound once on port 0 and closed, so one that is
    not this machine's is refused here, before any set-up, not when the server starts.
    """
    if not isinstance(host, str):
        raise ParameterError(what, f"must be an address such as 127.0.0.1, got {host!r}")
    text = host.strip()
    if "/" in text or "://" in text:
        raise ParameterError(what, f"{host!r} is a URL; give the address alone, e.g. "
                                   f"127.0.0.1 (and the port with port)")
    head, _, tail = text.rpartition(":")
    if tail.isdigit() and as_literal(head) is not None and as_literal(text) is None:
        raise ParameterError(what, f"{host!r} has a port; give the address alone ({head}) "
                                   f"and the port with port")
    literal = "0.0.0.0" if text == "" else as_literal(text)
    addresses = [literal] if literal is not None else hosts_file_addresses(text)
    if not addresses:
        raise ParameterError(what, f"{host!r} is neither an IPv4 or IPv6 address nor a name "
                                   f"{HOSTS_FILE} gives an address (names are not looked up "
                                   f"in DNS); give an address of this machine, e.g. 127.0.0.1")
    for a in addresses:
        why = None if a in _ALL_INTERFACES else bindable(a)
        if why is not None:
            shown = host if a == text else f"{host} ({a})"
            raise ParameterError(what, f"cannot listen on {shown}: {why}")
    return addresses


def is_loopback(addresses):
    """Whether every one of ``addresses`` (literal, as :func:`check_host` gives them) reaches
    this machine only."""
    return all(ipaddress.ip_address(a).is_loopback for a in addresses)

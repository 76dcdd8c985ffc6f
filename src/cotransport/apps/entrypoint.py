"""Container entrypoint: a service's Zenoh options from the environment, checked before it starts.

Every image runs ``python -m cotransport.apps.entrypoint [ARGS...]``: it reads which service the
image is (``COTRANSPORT_SERVICE``) and how it reaches Zenoh, refuses a bad setting with a
message that names the variable, then replaces itself with the service (``exec``), so the
service is PID 1 and receives SIGTERM from ``docker stop`` itself.

=============================  ==========================================================
``COTRANSPORT_SERVICE``        router, planner, pose_worker, predictor, sim, recorder,
                               viz, fetch_bridge (set by the image)
``COTRANSPORT_ZENOH_CONNECT``  endpoints to connect to, comma-separated
                               (``tcp/router:7447``; ``tls/host:7448`` needs a config file)
``COTRANSPORT_ZENOH_LISTEN``   endpoints to listen on (the router; optional for the others)
``COTRANSPORT_ZENOH_MODE``     client (default), peer or router (the router image: router)
``COTRANSPORT_ZENOH_CONFIG``   a Zenoh JSON5 file to start from (TLS, access control)
``COTRANSPORT_WORKER_ID``      pose_worker: its id (default: container host name and pid)
=============================  ==========================================================

``python -m cotransport.apps.entrypoint --check`` only checks and prints the command;
``--health`` is the compose healthcheck: the router listens, a client holds a connection to
one of its endpoints, ``planner serve`` answers ``/healthz``. The health path imports
nothing beyond the standard library, so a check every few seconds costs little.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import sys
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path


class SettingError(Exception):
    """An environment variable has a value the service cannot start with."""

    def __init__(self, variable: str, problem: str) -> None:
        self.variable = variable
        self.problem = problem
        super().__init__(f"{variable}: {problem}")


@dataclass(frozen=True)
class Service:
    """How to start one service.

    Attributes:
        module: What ``python -m`` runs.
        zenoh_subcommands: The subcommands that take the Zenoh options (they go after the
            subcommand); None if the options are top-level.
        takes_mode: Whether the service has ``--mode`` (the router is always a router).
    """

    module: str
    zenoh_subcommands: frozenset[str] | None = None
    takes_mode: bool = True


SERVICES = {
    "router": Service("cotransport.apps.router", takes_mode=False),
    "planner": Service("cotransport.services.planner", frozenset({"run", "serve"})),
    "pose_worker": Service("cotransport.services.pose_worker"),
    "predictor": Service("cotransport.services.predictor"),
    "sim": Service("cotransport.services.sim"),
    "recorder": Service("cotransport.services.recorder", frozenset({"record"})),
    "viz": Service("cotransport.services.viz"),
    "fetch_bridge": Service("cotransport.services.fetch_bridge"),
}
MODES = ("client", "peer", "router")
#: Zenoh link protocols whose locator is ``host:port``.
IP_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws")
#: The TLS files a tls endpoint needs, by the side of the link this node is on.
TLS_FILES = {
    "connect": ("root_ca_certificate", "connect_certificate", "connect_private_key"),
    "listen": ("root_ca_certificate", "listen_certificate", "listen_private_key"),
}
DEFAULT_API_PORT = 8000
#: cotransport.wire.keys.WORKER_ID (this module imports nothing of the package; a test
#: holds the two equal).
WORKER_ID = r"[A-Za-z0-9_-]{1,64}"
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,252})$")


@dataclass(frozen=True)
class Endpoint:
    """A Zenoh endpoint ``protocol/host:port`` (metadata after ``?`` or ``#`` kept aside)."""

    protocol: str
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.protocol}/{host}:{self.port}"


def parse_endpoint(text: str, variable: str) -> Endpoint:
    """``tcp/router:7447``, ``tls/10.0.0.1:7448``, ``tcp/[::1]:7447``; refuses anything else."""
    locator = re.split(r"[?#]", text.strip(), maxsplit=1)[0]
    protocol, sep, address = locator.partition("/")
    if not sep or protocol not in IP_PROTOCOLS:
        raise SettingError(
            variable,
            f"{text!r} is not an endpoint: expected PROTOCOL/HOST:PORT with PROTOCOL one of "
            + ", ".join(IP_PROTOCOLS),
        )
    match = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d{1,5})|([^:\[\]]+):(\d{1,5})", address)
    if match is None:
        raise SettingError(variable, f"{text!r}: expected HOST:PORT after {protocol}/")
    host = match.group(1) or match.group(3)
    port = int(match.group(2) or match.group(4))
    if not 1 <= port <= 65535:
        raise SettingError(variable, f"{text!r}: port {port} is not in 1-65535")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if _HOST.fullmatch(host) is None:
            raise SettingError(variable, f"{text!r}: {host!r} is not a host name") from None
    return Endpoint(protocol, host, port)


def parse_endpoints(env: Mapping[str, str], variable: str) -> list[str]:
    """The comma- or space-separated endpoints of ``variable`` (empty if unset)."""
    raw = env.get(variable, "")
    items = [item for item in re.split(r"[,\s]+", raw) if item]
    for item in items:
        parse_endpoint(item, variable)
    return items


def _tls_settings(config_file: str) -> dict[str, object]:
    """The ``transport/link/tls`` section of a Zenoh config file (parsed by Zenoh itself)."""
    import zenoh  # only on the start path: the health check must stay light

    try:
        conf = zenoh.Config.from_file(config_file)
    except Exception as exc:  # zenoh raises its own ZError for any parse failure
        raise SettingError("COTRANSPORT_ZENOH_CONFIG", f"{config_file}: {exc}") from None
    settings = json.loads(conf.get_json("transport/link/tls"))
    return settings if isinstance(settings, dict) else {}


def check_tls(config_file: str | None, sides: set[str]) -> None:
    """A tls endpoint needs a config file naming a CA, this node's certificate and key, all
    readable; ``sides`` is {"connect"}, {"listen"} or both."""
    if config_file is None:
        raise SettingError(
            "COTRANSPORT_ZENOH_CONFIG",
            "a tls/ endpoint needs a Zenoh config file with transport/link/tls "
            "(deploy/zenoh/client-tls.json5, router-tls.json5)",
        )
    tls = _tls_settings(config_file)
    for side in sorted(sides):
        for key in TLS_FILES[side]:
            value = tls.get(key)
            if not value:
                raise SettingError(
                    "COTRANSPORT_ZENOH_CONFIG",
                    f"{config_file}: transport/link/tls/{key} is not set ({side} over tls)",
                )
            why = file_problem(Path(str(value)))
            if why is not None:
                raise SettingError(
                    "COTRANSPORT_ZENOH_CONFIG",
                    f"{config_file}: transport/link/tls/{key} = {value} {why}",
                )


def file_problem(path: Path) -> str | None:
    """Why ``path`` is not a file this process can read, or None.

    A directory passes ``os.access(R_OK)``, and compose makes an empty one where a bind
    mount's source is missing (a wrong file name): Zenoh then waits silently for a
    certificate it can never load, so only a regular file will do.
    """
    if not path.exists():
        return "does not exist"
    if not path.is_file():
        return (
            "is not a regular file (compose makes an empty folder where a mounted file is "
            "missing on the host)"
        )
    if not os.access(path, os.R_OK):
        return f"is not readable by this user (uid {os.getuid()}: chown it on the host)"
    return None


def service_of(env: Mapping[str, str]) -> tuple[str, Service]:
    name = env.get("COTRANSPORT_SERVICE", "")
    if name not in SERVICES:
        raise SettingError(
            "COTRANSPORT_SERVICE", f"{name!r} is not one of " + ", ".join(sorted(SERVICES))
        )
    return name, SERVICES[name]


def command(env: Mapping[str, str], args: Sequence[str]) -> list[str]:
    """The service's ``python -m`` argv: ``args`` with the Zenoh options of ``env`` appended.

    Raises:
        SettingError: A variable is missing or malformed, or a TLS file is unreadable.
    """
    name, service = service_of(env)
    args = list(args)
    mode = env.get("COTRANSPORT_ZENOH_MODE") or ("router" if name == "router" else "client")
    if mode not in MODES:
        raise SettingError("COTRANSPORT_ZENOH_MODE", f"{mode!r} is not one of {', '.join(MODES)}")
    if name == "router" and mode != "router":
        raise SettingError("COTRANSPORT_ZENOH_MODE", "the router image only runs mode router")
    connect = parse_endpoints(env, "COTRANSPORT_ZENOH_CONNECT")
    listen = parse_endpoints(env, "COTRANSPORT_ZENOH_LISTEN")
    config_file = env.get("COTRANSPORT_ZENOH_CONFIG") or None
    if config_file is not None and (why := file_problem(Path(config_file))) is not None:
        raise SettingError("COTRANSPORT_ZENOH_CONFIG", f"{config_file} {why}")

    zenoh_args: list[str] = []
    if service.takes_mode:
        zenoh_args += ["--mode", mode]
    if mode == "client" and not connect and "--connect" not in args:
        raise SettingError(
            "COTRANSPORT_ZENOH_CONNECT",
            "not set: a client needs its router's endpoint, e.g. tcp/router:7447",
        )
    if mode == "router" and not listen and "--listen" not in args:
        raise SettingError("COTRANSPORT_ZENOH_LISTEN", "not set: e.g. tcp/0.0.0.0:7447")
    zenoh_args += [a for e in connect for a in ("--connect", e)]
    zenoh_args += [a for e in listen for a in ("--listen", e)]
    if config_file is not None:
        zenoh_args += ["--zenoh-config", config_file]
    sides = {"connect"} if any(e.startswith("tls/") for e in connect) else set()
    if any(e.startswith("tls/") for e in listen):
        sides.add("listen")
    if sides:
        check_tls(config_file, sides)

    if name == "pose_worker" and env.get("COTRANSPORT_WORKER_ID") and "--id" not in args:
        worker_id = env["COTRANSPORT_WORKER_ID"]
        if re.fullmatch(WORKER_ID, worker_id) is None:  # keys.WORKER_ID's (stdlib only here)
            raise SettingError("COTRANSPORT_WORKER_ID", f"{worker_id!r}: use {WORKER_ID}")
        zenoh_args += ["--id", worker_id]

    subcommands = service.zenoh_subcommands
    if subcommands is not None and (not args or args[0] not in subcommands):
        return [sys.executable, "-m", service.module, *args]  # e.g. recorder repair
    return [sys.executable, "-m", service.module, *args, *zenoh_args]


# ---------------------------------------------------------------------- health


def _sockets(state: str) -> set[tuple[int, int]]:
    """(local port, remote port) of this network namespace's TCP sockets in ``state``
    (01 established, 0A listening), from /proc/net/tcp and tcp6."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == state:
                local_port = int(fields[1].rsplit(":", 1)[1], 16)
                remote_port = int(fields[2].rsplit(":", 1)[1], 16)
                found.add((local_port, remote_port))
    return found


def _pid1_args() -> list[str]:
    try:
        return Path("/proc/1/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def health(env: Mapping[str, str], running: Sequence[str] | None = None) -> str:
    """Why the service is healthy, in words; raises SettingError (with the reason) if not.

    Args:
        running: The service's argv (default: PID 1's, i.e. the container's service).
    """
    name, _ = service_of(env)
    argv = list(running) if running is not None else _pid1_args()
    if name == "router" or env.get("COTRANSPORT_ZENOH_MODE") == "router":
        ports = {parse_endpoint(e, "COTRANSPORT_ZENOH_LISTEN").port
                 for e in parse_endpoints(env, "COTRANSPORT_ZENOH_LISTEN")}  # fmt: skip
        listening = {local for local, _ in _sockets("0A")}
        if not ports or not ports <= listening:
            raise SettingError("health", f"not listening on every port of {sorted(ports)}")
        return f"listening on {sorted(ports)}"
    if name == "planner" and "serve" in argv:
        port = env.get("COTRANSPORT_PORT") or str(DEFAULT_API_PORT)
        if "--port" in argv[:-1]:
            port = argv[argv.index("--port") + 1]
        url = f"http://127.0.0.1:{port}/healthz"
        try:
            with urllib.request.urlopen(url, timeout=3) as response:
                if response.status != 200:
                    raise SettingError("health", f"{url} answered {response.status}")
        except (urllib.error.URLError, OSError) as exc:
            raise SettingError("health", f"{url}: {exc}") from None
    ports = {parse_endpoint(e, "COTRANSPORT_ZENOH_CONNECT").port
             for e in parse_endpoints(env, "COTRANSPORT_ZENOH_CONNECT")}  # fmt: skip
    connected = {remote for _, remote in _sockets("01")} & ports
    if not connected:
        raise SettingError("health", f"no connection to the router (ports {sorted(ports)})")
    return f"connected to port {sorted(connected)}"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    env = os.environ
    try:
        if args[:1] == ["--health"]:
            print(health(env))
            return 0
        argv_out = command(env, args[1:] if args[:1] == ["--check"] else args)
    except SettingError as exc:
        where = "unhealthy" if args[:1] == ["--health"] else "refusing to start"
        print(f"cotransport-entrypoint: {where}: {exc}", file=sys.stderr)
        return 2
    if args[:1] == ["--check"]:
        print(" ".join(argv_out))
        return 0
    sys.stdout.flush()
    os.execv(argv_out[0], argv_out)
    return 0  # not reached


if __name__ == "__main__":
    raise SystemExit(main())

"""Scenario files for ``foxhunt run``: which nodes, where, how they are wired, how they are supervised.

A scenario is a TOML file::

    [run]
    name = "two-rovers"         # names the run folder: letters, digits, _ . - (default: the file name)
    clock = "lockstep"          # lockstep (deterministic, lossless) | realtime
    seed = 1                    # 0 .. MAX_SEED (each receiver's seed is seed * 1000 + its index)
    seconds = 6.0               # mission length, seconds of samples
    rate_hz = 2e6
    profile = "twin2023"        # channel profile name or TOML path (relative to the scenario)
    transport = "ipc"           # ipc | tcp (loopback ports picked at start)
    rx_mode = "aerpaw"          # sounder receiver of the UAV nodes: aerpaw | fast

    [[rover]]                   # one or more; each sends its own Gold code
    name = "rover1"
    gold = 0
    east_m = 120.0
    north_m = 60.0
    up_m = 1.5

    [[uav]]                     # one or more
    name = "uav1"
    alt_m = 40.0
    speed_mps = 8.0
    waypoints = [[0.0, 0.0], [150.0, 0.0], [150.0, 100.0]]   # east, north (m); the first is the start

    [strategy]
    name = "centroid"           # centroid | raise (fault injection: raises at raise_at_s)
    # raise_at_s = 2.0          # only with name = "raise"

    [supervise]
    restart = "on-failure"      # default policy: never | on-failure | always
    max_restarts = 3
    backoff_s = 0.5
    [supervise.nodes]           # per-node policy overrides, by node name
    strategy = "never"

Nodes may run on several hosts. ``[hosts]`` names each host by the interface address (IPv4) its
nodes bind and the others reach it at; ``[run] host`` places the channel emulator and the strategy
(the *control* host, default the first one), and a ``host`` key in a ``[[rover]]`` or ``[[uav]]``
places that rover's transmitter, or that UAV's vehicle and receiver. Every host then runs
``foxhunt run SCENARIO.toml --host NAME`` on its own copy of the file; the addresses are fixed
by the file (``port_base`` + a node's index), so no host needs to ask another::

    [hosts]
    ground = { address = "10.0.0.1" }
    field = { address = "10.0.0.2" }

    [run]
    transport = "tcp"           # required with [hosts]
    host = "ground"
    port_base = 47100           # ports port_base .. port_base + 2 + rovers + UAVs
    curve = "keys"              # CURVE key folder (python -m vusrp keys DIR), the same on every host;
                                # required when an address is not loopback, unless insecure = true

    [[uav]]
    host = "field"

Every error names the file, the line (when the key is in the file) and the field; out-of-range
values (negative rates, altitudes outside the field's limits, waypoints outside the UAV area, an
unknown strategy) are refused here, before any process starts.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError

__all__ = ["RoverSpec", "UavSpec", "StrategySpec", "SuperviseSpec", "Scenario", "load_scenario",
           "STRATEGIES", "POLICIES", "LOCAL_HOST", "MAX_SEED", "RX_SEED_STRIDE"]

STRATEGIES = ("centroid", "raise")
POLICIES = ("never", "on-failure", "always")
MAX_ROVERS = 16
MAX_UAVS = 8
MAX_WAYPOINTS = 1000   # per UAV (they travel on the vehicle node's command line)
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
# [run] name: the default run folder is ./foxhunt-runs/NAME, so one path component, no "/", no
# NUL, no leading dot (not "." or ".."); hyphens and capitals are allowed ("two-rovers")
_RUN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
LOCAL_HOST = "local"  # the one host of a scenario without [hosts]
# UAV j's receiver noise seed is seed * RX_SEED_STRIDE + j (run_cli), and vusrp takes a device
# seed up to 2**63 - 1: the largest scenario seed that keeps every derived seed within it
RX_SEED_STRIDE = 1000
VUSRP_MAX_SEED = 2 ** 63 - 1
MAX_SEED = (VUSRP_MAX_SEED - (MAX_UAVS - 1)) // RX_SEED_STRIDE


@dataclass(frozen=True)
class RoverSpec:
    name: str
    gold: int
    east_m: float
    north_m: float
    up_m: float = 1.5
    host: str = LOCAL_HOST


@dataclass(frozen=True)
class UavSpec:
    name: str
    waypoints: tuple[tuple[float, float], ...]
    alt_m: float = 40.0
    speed_mps: float = 8.0
    host: str = LOCAL_HOST


@dataclass(frozen=True)
class StrategySpec:
    name: str = "centroid"
    raise_at_s: float = math.inf


@dataclass(frozen=True)
class SuperviseSpec:
    restart: str = "on-failure"
    max_restarts: int = 3
    backoff_s: float = 0.5
    nodes: dict = field(default_factory=dict)

    def policy(self, node: str) -> str:
        return self.nodes.get(node, "never" if node == "strategy" else self.restart)


@dataclass(frozen=True)
class Scenario:
    path: Path
    name: str
    clock: str
    seed: int
    seconds: float
    rate_hz: float
    profile: str
    transport: str
    rx_mode: str
    rovers: tuple[RoverSpec, ...]
    uavs: tuple[UavSpec, ...]
    strategy: StrategySpec
    supervise: SuperviseSpec
    hosts: dict = field(default_factory=lambda: {LOCAL_HOST: None})  # name -> interface address (None: local)
    host: str = LOCAL_HOST  # the control host: channel emulator and strategy
    port_base: int | None = None
    curve_dir: str | None = None

    @property
    def multi_host(self) -> bool:
        """True when the scenario names its hosts (fixed tcp addresses, ``foxhunt run --host``)."""
        return LOCAL_HOST not in self.hosts

    def node_host(self, node: str) -> str:
        """The host that runs node *node* (``strategy``, ``channel``, ``tx-R``, ``vehicle-U``, ``rx-U``)."""
        kind, _, name = node.partition("-")
        if kind == "tx":
            return next(r.host for r in self.rovers if r.name == name)
        if kind in ("vehicle", "rx"):
            return next(u.host for u in self.uavs if u.name == name)
        return self.host

    def binder_host(self, address: str) -> str:
        """The host whose node binds socket *address* (``strategy``, ``strategy-poses``, ``poses``,
        ``tx-R``, ``rx-U``): transmitters bind their own; the emulator binds the receivers' and the
        poses'; the strategy its two."""
        return self.node_host(address) if address.startswith("tx-") else self.host

    def node_names(self) -> list[str]:
        """The names the supervisor gives this scenario's nodes (``run_cli.build_nodes``)."""
        return (["strategy", "channel"] + [f"tx-{r.name}" for r in self.rovers]
                + [n for u in self.uavs for n in (f"vehicle-{u.name}", f"rx-{u.name}")])

    def nodes_on(self, host: str) -> list[str]:
        """The nodes placed on *host* (none for a host of ``[hosts]`` that nothing is placed on)."""
        return [n for n in self.node_names() if self.node_host(n) == host]

    def address_names(self) -> list[str]:
        """Every bound socket, in the fixed order that gives each its port."""
        return (["strategy", "strategy-poses", "poses"] + [f"tx-{r.name}" for r in self.rovers]
                + [f"rx-{u.name}" for u in self.uavs])


class _Where:
    """Finds the line of a key in the TOML text, for error messages."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()

    def line(self, table: str, index: int | None, key: str | None) -> int | None:
        current, count = None, {}
        for no, raw in enumerate(self.lines, 1):
            line = raw.strip()
            m = re.match(r"^\[\[\s*([\w.]+)\s*\]\]", line) or re.match(r"^\[\s*([\w.]+)\s*\]", line)
            if m:
                current = m.group(1)
                count[current] = count.get(current, -1) + 1
                if key is None and current == table and (index is None or count[current] == index):
                    return no
                continue
            if current == table and (index is None or count.get(table) == index) and key is not None \
                    and re.match(rf"^{re.escape(key)}\s*=", line):
                return no
        return None

    def error(self, table: str, index: int | None, key: str | None, message: str) -> ConfigError:
        line = self.line(table, index, key)
        where = f"{self.path}" + (f":{line}" if line else "")
        name = table + (f"[{index}]" if index is not None else "") + (f".{key}" if key else "")
        return ConfigError(f"{where}: {name}: {message}")


def _get(where: _Where, table: dict, tname: str, index, key, kind, default=None, *, lo=None, hi=None,
         choices=None, required=False):
    if key not in table:
        if required:
            raise where.error(tname, index, None, f"'{key}' is required")
        return default
    value = table[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise where.error(tname, index, key, f"{value!r} must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise where.error(tname, index, key, f"{value!r} must be finite")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise where.error(tname, index, key, f"{value!r} must be an integer")
    elif kind is str:
        if not isinstance(value, str):
            raise where.error(tname, index, key, f"{value!r} must be a string")
    if lo is not None and value < lo or hi is not None and value > hi:
        raise where.error(tname, index, key, f"{value!r} is out of range [{lo}, {hi}]")
    if choices is not None and value not in choices:
        raise where.error(tname, index, key, f"{value!r} must be one of {', '.join(choices)}")
    return value


def _known(where: _Where, table: dict, tname: str, index, keys: set[str]) -> None:
    unknown = sorted(set(table) - keys)
    if unknown:
        raise where.error(tname, index, unknown[0], f"unknown key (known: {', '.join(sorted(keys))})")


def load_scenario(path: str | Path, *, field_path: str | Path | None = None) -> Scenario:
    """Read and validate a scenario file.

    Raises
    ------
    ConfigError
        Naming the file, the line and the field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read scenario: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    where = _Where(path, text)
    unknown = sorted(set(data) - {"run", "rover", "uav", "strategy", "supervise", "hosts"})
    if unknown:
        raise where.error(unknown[0], None, None,
                          "unknown table (known: run, rover, uav, strategy, supervise, hosts)")
    run = data.get("run")
    if not isinstance(run, dict):
        raise ConfigError(f"{path}: [run] table is required")
    _known(where, run, "run", None, {"name", "clock", "seed", "seconds", "rate_hz", "profile", "transport",
                                     "rx_mode", "host", "port_base", "curve", "insecure"})
    name = _get(where, run, "run", None, "name", str, None)
    if name is None:  # from the file name, made a valid run name ("my scenario.toml": my_scenario)
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem).lstrip(".")[:64] or "scenario"
        if not _RUN_NAME.match(name):
            name = "scenario"
    elif not _RUN_NAME.match(name):
        raise where.error("run", None, "name", f"{name!r} must match {_RUN_NAME.pattern} (it names the run "
                          "folder ./foxhunt-runs/NAME: one path component)")
    clock = _get(where, run, "run", None, "clock", str, "lockstep", choices=("lockstep", "realtime"))
    seed = _get(where, run, "run", None, "seed", int, 0)
    if not 0 <= seed <= MAX_SEED:
        raise where.error("run", None, "seed", f"{seed!r} is out of range [0, {MAX_SEED}]: UAV j's receiver "
                          f"noise seed is seed * {RX_SEED_STRIDE} + j, and vusrp takes seeds up to "
                          f"{VUSRP_MAX_SEED} (2**63 - 1)")
    seconds = _get(where, run, "run", None, "seconds", float, required=True, lo=0.1, hi=3600.0)
    rate_hz = _get(where, run, "run", None, "rate_hz", float, 2e6, lo=1e5, hi=61.44e6)
    profile = _get(where, run, "run", None, "profile", str, "twin2023")
    if profile.endswith(".toml") and not Path(profile).is_absolute():
        profile = str((path.parent / profile).resolve())
    transport = _get(where, run, "run", None, "transport", str, "ipc", choices=("ipc", "tcp"))
    rx_mode = _get(where, run, "run", None, "rx_mode", str, "aerpaw", choices=("aerpaw", "fast"))
    from channel.errors import ChannelError
    from channel.profile import load_profile

    try:
        load_profile(profile)
    except ChannelError as exc:
        raise where.error("run", None, "profile", str(exc)) from exc

    hosts, control, port_base, curve_dir = _placement(where, path, data, run, transport)

    def host_of(table: dict, tname: str, index: int) -> str:
        name = _get(where, table, tname, index, "host", str, control)
        if name not in hosts:
            raise where.error(tname, index, "host", f"{name!r} is not a host of [hosts] ({', '.join(hosts)})")
        return name

    from .field import Field
    from shapely.geometry import Point

    fld = Field.load(field_path) if field_path else Field.load()
    rovers_raw = data.get("rover", [])
    if not isinstance(rovers_raw, list) or not 1 <= len(rovers_raw) <= MAX_ROVERS:
        raise ConfigError(f"{path}: [[rover]]: 1 to {MAX_ROVERS} rovers are required")
    rovers = []
    for i, r in enumerate(rovers_raw):
        if not isinstance(r, dict):  # rover = [1]: a TypeError in _known otherwise
            raise where.error("rover", i, None, f"{r!r} must be a table ([[rover]] with name, east_m, ...)")
        _known(where, r, "rover", i, {"name", "gold", "east_m", "north_m", "up_m", "host"})
        rname = _get(where, r, "rover", i, "name", str, f"rover{i + 1}")
        if not _NAME.match(rname):
            raise where.error("rover", i, "name", f"{rname!r} must match {_NAME.pattern}")
        rovers.append(RoverSpec(
            rname, _get(where, r, "rover", i, "gold", int, i, lo=0, hi=4094),
            _get(where, r, "rover", i, "east_m", float, required=True, lo=-1e5, hi=1e5),
            _get(where, r, "rover", i, "north_m", float, required=True, lo=-1e5, hi=1e5),
            _get(where, r, "rover", i, "up_m", float, 1.5, lo=0.0, hi=100.0), host_of(r, "rover", i)))
    golds = [r.gold for r in rovers]
    if len(set(golds)) != len(golds):
        raise where.error("rover", None, None, f"every rover needs its own Gold code, got {golds}")
    uavs_raw = data.get("uav", [])
    if not isinstance(uavs_raw, list) or not 1 <= len(uavs_raw) <= MAX_UAVS:
        raise ConfigError(f"{path}: [[uav]]: 1 to {MAX_UAVS} UAVs are required")
    uavs = []
    for i, u in enumerate(uavs_raw):
        if not isinstance(u, dict):
            raise where.error("uav", i, None, f"{u!r} must be a table ([[uav]] with name, waypoints, ...)")
        _known(where, u, "uav", i, {"name", "alt_m", "speed_mps", "waypoints", "host"})
        uname = _get(where, u, "uav", i, "name", str, f"uav{i + 1}")
        if not _NAME.match(uname):
            raise where.error("uav", i, "name", f"{uname!r} must match {_NAME.pattern}")
        alt = _get(where, u, "uav", i, "alt_m", float, 40.0, lo=fld.min_alt_m, hi=fld.max_alt_m)
        speed = _get(where, u, "uav", i, "speed_mps", float, 8.0, lo=0.1, hi=fld.max_speed_mps)
        wps = u.get("waypoints")
        if not isinstance(wps, list) or not wps:
            raise where.error("uav", i, "waypoints" if "waypoints" in u else None,
                              "a list of [east_m, north_m] pairs is required")
        if len(wps) > MAX_WAYPOINTS:
            # they travel on the vehicle node's command line: 40,000 exceeded the system's limit
            raise where.error("uav", i, "waypoints", f"{len(wps)} waypoints; at most {MAX_WAYPOINTS}")
        points = []
        for k, wp in enumerate(wps):
            if (not isinstance(wp, list) or len(wp) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                               for v in wp)):
                raise where.error("uav", i, "waypoints", f"waypoint {k} {wp!r} must be [east_m, north_m]")
            if not fld.uav_area.buffer(1e-6).contains(Point(wp)):
                raise where.error("uav", i, "waypoints", f"waypoint {k} {wp!r} is outside the UAV area")
            points.append((float(wp[0]), float(wp[1])))
        uavs.append(UavSpec(uname, tuple(points), alt, speed, host_of(u, "uav", i)))
    names = [r.name for r in rovers] + [u.name for u in uavs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: rover and UAV names must be unique, got {names}")
    st = data.get("strategy", {})
    if not isinstance(st, dict):
        raise where.error("strategy", None, None, f"{st!r} must be a table ([strategy] with name, ...)")
    _known(where, st, "strategy", None, {"name", "raise_at_s"})
    strategy = StrategySpec(_get(where, st, "strategy", None, "name", str, "centroid", choices=STRATEGIES),
                            _get(where, st, "strategy", None, "raise_at_s", float, math.inf, lo=0.0))
    if "raise_at_s" in st and strategy.name != "raise":  # it would be silently ignored
        raise where.error("strategy", None, "raise_at_s", f"applies only to strategy 'raise' (the fault "
                          f"injection), not {strategy.name!r}")
    sv = data.get("supervise", {})
    if not isinstance(sv, dict):
        raise where.error("supervise", None, None, f"{sv!r} must be a table ([supervise] with restart, ...)")
    _known(where, sv, "supervise", None, {"restart", "max_restarts", "backoff_s", "nodes"})
    nodes = sv.get("nodes", {})
    if not isinstance(nodes, dict):
        raise where.error("supervise", None, "nodes", "must be a table of node = policy")
    # the names the supervisor gives its nodes (run_cli, Scenario.node_names): a misspelt one
    # would be silently ignored
    node_names = (["strategy", "channel"] + [f"tx-{r.name}" for r in rovers]
                  + [n for u in uavs for n in (f"vehicle-{u.name}", f"rx-{u.name}")])
    for node, pol in nodes.items():
        if node not in node_names:
            raise where.error("supervise.nodes", None, node, f"{node!r} is not a node of this scenario "
                              f"(nodes: {', '.join(node_names)})")
        if not isinstance(pol, str) or pol not in POLICIES:
            raise where.error("supervise.nodes", None, node, f"{pol!r} must be one of {', '.join(POLICIES)}")
    supervise = SuperviseSpec(_get(where, sv, "supervise", None, "restart", str, "on-failure", choices=POLICIES),
                              _get(where, sv, "supervise", None, "max_restarts", int, 3, lo=0, hi=100),
                              _get(where, sv, "supervise", None, "backoff_s", float, 0.5, lo=0.0, hi=60.0),
                              dict(nodes))
    if port_base is not None and port_base + 3 + len(rovers) + len(uavs) > 65535:
        raise where.error("run", None, "port_base", f"{port_base} leaves too few ports for "
                          f"{3 + len(rovers) + len(uavs)} sockets")
    return Scenario(path, name, clock, seed, seconds, rate_hz, profile, transport, rx_mode, tuple(rovers),
                    tuple(uavs), strategy, supervise, hosts, control, port_base, curve_dir)


def _placement(where: _Where, path: Path, data: dict, run: dict, transport: str):
    """``[hosts]`` and the placement keys of ``[run]``: (hosts, control host, port_base, curve dir)."""
    curve = _get(where, run, "run", None, "curve", str, None)
    curve_dir = None
    if curve is not None:
        curve_path = Path(curve) if Path(curve).is_absolute() else (path.parent / curve).resolve()
        if any(c in str(curve_path) for c in ",="):
            # the folder goes into device args (key=value,...): a ',' or '=' there split them
            raise where.error("run", None, "curve", f"{curve_path}: a CURVE key folder's path may not hold ',' or '='")
        if not (curve_path / "server.key").is_file() or not (curve_path / "client.key_secret").is_file():
            raise where.error("run", None, "curve", f"{curve_path} holds no CURVE keys "
                              f"(make them with: python -m vusrp keys {curve_path})")
        curve_dir = str(curve_path)
    insecure = run.get("insecure", False)
    if not isinstance(insecure, bool):
        raise where.error("run", None, "insecure", f"{insecure!r} must be true or false")
    raw = data.get("hosts")
    if raw is None:
        for key in ("host", "port_base"):
            if key in run:
                raise where.error("run", None, key, "needs a [hosts] table")
        return {LOCAL_HOST: None}, LOCAL_HOST, None, curve_dir
    if not isinstance(raw, dict) or not raw:
        raise where.error("hosts", None, None, "must name at least one host: NAME = { address = \"IP\" }")
    import ipaddress

    hosts = {}
    for hname, spec in raw.items():
        if not _NAME.match(hname) or hname == LOCAL_HOST:
            raise where.error("hosts", None, hname, f"{hname!r} must match {_NAME.pattern} (and not be "
                              f"{LOCAL_HOST!r})")
        if not isinstance(spec, dict) or set(spec) != {"address"} or not isinstance(spec["address"], str):
            raise where.error("hosts", None, hname, "must be { address = \"IP\" } (the interface its nodes bind)")
        try:
            address = ipaddress.ip_address(spec["address"])
        except ValueError:
            raise where.error("hosts", None, hname, f"address {spec['address']!r} is not an IP address") from None
        if address.is_unspecified:
            raise where.error("hosts", None, hname, f"address {spec['address']!r} is a wildcard; name the "
                              "interface the other hosts reach")
        if address.version != 4:  # the nodes' ZeroMQ sockets do not enable IPv6: they could never bind
            raise where.error("hosts", None, hname, f"address {spec['address']!r} is IPv6, which foxhunt run "
                              "does not support; give the host's IPv4 address")
        hosts[hname] = address
    if transport != "tcp":
        raise where.error("run", None, "transport" if "transport" in run else None,
                          "nodes on [hosts] talk over tcp: set transport = \"tcp\"")
    control = _get(where, run, "run", None, "host", str, next(iter(hosts)))
    if control not in hosts:
        raise where.error("run", None, "host", f"{control!r} is not a host of [hosts] ({', '.join(hosts)})")
    port_base = _get(where, run, "run", None, "port_base", int, required=True, lo=1024, hi=65000)
    if curve_dir is None and not insecure and not all(a.is_loopback for a in hosts.values()):
        raise where.error("run", None, None, "hosts with non-loopback addresses need CURVE: set curve = "
                          "\"DIR\" (python -m vusrp keys DIR), or insecure = true to run them in the clear")
    return {h: str(a) for h, a in hosts.items()}, control, port_base, curve_dir

"""Mosquitto configuration for a swarm, and a broker process for tests and local runs.

``generate_swarm_config`` writes into one directory:

* ``mosquitto.conf``: one listener on loopback (``127.0.0.1:<port>``), ``set_tcp_nodelay true``,
  ``persistence false``, the resource limits of ``BrokerLimits`` (``max_packet_size`` sized from the
  largest message of ``messages.py``, queue, inflight, connection and memory bounds); when ``secure``:
  ``allow_anonymous false``, ``password_file``, ``acl_file``, ``use_username_as_clientid true`` (a
  client's id is its user name, so nobody can take over another agent's session by reusing its client id
  without its password);
* ``passwd``: one random password per user (``secrets.token_urlsafe(24)``), hashed with
  ``mosquitto_passwd -U`` when that binary is on PATH, otherwise with the same PBKDF2-SHA512 format
  (``$7$101$salt$hash``) computed by ``hashlib``;
* ``acl``: per user, see ``acl_text``;
* with ``tls=True``: ``ca.crt`` (a fresh CA; its key is deleted once the server certificate is signed)
  and ``server.crt``/``server.key`` (P-256, SAN 127.0.0.1 + localhost) made with the ``openssl`` command
  line tool (the ``cryptography`` package is not a dependency of the project), and the listener speaks
  TLS >= 1.2 only.

Secrets (``credentials.json``: user name -> clear password, for the client processes; ``server.key``)
go to ``secrets_dir`` (default: the config directory), which should be a private runtime folder
(``private_runtime_dir``: mode 0700, outside any output folder, removed by the caller at the end), so
that the config directory itself holds only hashes and public files and can be kept with the results.

User names: ``agent-<id>`` for agents, ``ground-station`` for the ground station.

``MosquittoBroker`` runs ``mosquitto -c mosquitto.conf`` as a child process (its own process group, killed by
the kernel when this process dies: ``encircle.procs``), waits until the port accepts
TCP connections, can be stopped and started again on the same port (fault tests), and stops the process
on ``__exit__``, garbage collection and interpreter exit.
"""

from __future__ import annotations

import atexit
import base64
import getpass
import hashlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import weakref
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from encircle.procs import child_popen_kwargs

from .messages import MAX_AGENT_ID, MAX_PAYLOAD, SIZES, MsgType
from .topics import swarm_prefix

GROUND_STATION_USER = "ground-station"
INSTALL_HINT = "mosquitto is not on PATH; install it with `apt-get install mosquitto` (Debian/Ubuntu)"


class BrokerError(RuntimeError):
    pass


class MosquittoNotFound(BrokerError):
    pass


class Role(str, Enum):
    HUNTER = "hunter"
    RECON = "recon"


@dataclass(frozen=True)
class AgentSpec:
    agent_id: int
    role: Role = Role.HUNTER
    group: int | None = None


# --------------------------------------------------------------------------------------------- limits

#: longest topic of the scheme: ``encircle/<64-character swarm>/cmd/group/65534``
MAX_TOPIC_LEN = len("encircle/") + 64 + len("/cmd/group/") + len(str(MAX_AGENT_ID))
#: what an MQTT v5 packet adds to a payload at most for our clients: fixed header (1 + 4-byte remaining
#: length), topic length (2) + topic, packet id (2), properties (4-byte length + message expiry and slack)
_PUBLISH_OVERHEAD = 1 + 4 + 2 + MAX_TOPIC_LEN + 2 + 4 + 32


def largest_message() -> int:
    """Largest payload of the wire format (``messages.py``): a COMMAND with a ``MAX_PAYLOAD`` formation."""
    return max(max(SIZES.values()), SIZES[MsgType.COMMAND] + MAX_PAYLOAD)


def largest_packet() -> int:
    """Largest MQTT packet a swarm client legitimately sends or receives: the PUBLISH of the largest
    message on the longest topic (CONNECT with a 256-byte password and SUBSCRIBE, which ``MqttClient``
    splits, stay below it)."""
    return largest_message() + _PUBLISH_OVERHEAD


def _round_up(n: int, step: int) -> int:
    return -(-n // step) * step


@dataclass(frozen=True)
class BrokerLimits:
    """Resource bounds written into ``mosquitto.conf`` (mosquitto 2.0 options; see ``man mosquitto.conf``).

    ``max_packet_size``: twice the largest packet we define, rounded up to 1 KiB (3 KiB for version 1 of
    the wire format); mosquitto disconnects a client that sends a bigger packet as soon as it has read the
    packet's length, before it allocates the payload. ``max_queued_messages``/``max_queued_bytes``: QoS 1
    messages queued per client beyond those in flight (more are dropped); ``max_inflight_messages``:
    QoS 1 messages in flight per client; ``max_connections``: per listener; ``memory_limit``: the broker's
    heap (bytes). mosquitto 2.0 has no per-client message-rate limit; see docs/swarm.md.
    """

    max_packet_size: int = field(default_factory=lambda: _round_up(2 * largest_packet(), 1024))
    max_queued_messages: int = 200
    max_queued_bytes: int = 1 << 20
    max_inflight_messages: int = 20
    max_connections: int = -1  # -1: unlimited; generate_swarm_config sizes it from the swarm
    memory_limit: int = 256 << 20

    def __post_init__(self) -> None:
        if not self.max_packet_size >= max(20, largest_packet()):
            raise ValueError(f"max_packet_size {self.max_packet_size} < the largest packet we send ({largest_packet()} B)")

    def conf_lines(self) -> list[str]:
        return [
            f"max_packet_size {self.max_packet_size}",
            f"max_queued_messages {self.max_queued_messages}",
            f"max_queued_bytes {self.max_queued_bytes}",
            f"max_inflight_messages {self.max_inflight_messages}",
            f"memory_limit {self.memory_limit}",
        ]


def swarm_connection_limit(n_clients: int) -> int:
    """Connections a swarm's listener accepts: every client four times over (reconnects, tools) + 64."""
    return 4 * int(n_clients) + 64


def private_runtime_dir(prefix: str = "encircle-secrets-") -> Path:
    """A new folder only this user can enter (0700) for secrets of one run: under ``$XDG_RUNTIME_DIR``
    (a tmpfs, per user) when set, otherwise the system temporary folder. The caller removes it."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    if not (base and os.path.isdir(base) and os.access(base, os.W_OK)):
        base = None
    d = Path(tempfile.mkdtemp(prefix=prefix, dir=base))  # mkdtemp creates it 0700
    os.chmod(d, 0o700)
    return d


def agent_username(agent_id: int) -> str:
    return f"agent-{agent_id}"


def find_mosquitto() -> str:
    """Path of the ``mosquitto`` binary; raises ``MosquittoNotFound`` with the install hint."""
    path = shutil.which("mosquitto") or next(
        (p for p in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto") if os.access(p, os.X_OK)), None
    )
    if path is None:
        raise MosquittoNotFound(INSTALL_HINT)
    return path


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------------------------- files


def _normalize_agents(agents: Iterable[AgentSpec] | Mapping[int, str | Role]) -> list[AgentSpec]:
    if isinstance(agents, Mapping):
        agents = [AgentSpec(int(i), Role(r)) for i, r in agents.items()]
    out = [a if isinstance(a, AgentSpec) else AgentSpec(*a) for a in agents]
    ids = [a.agent_id for a in out]
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate agent ids")
    return [AgentSpec(a.agent_id, Role(a.role), a.group) for a in out]


def acl_text(swarm: str, agents: Iterable[AgentSpec], ground_station: bool = True) -> str:
    """Mosquitto ACL: agents publish only their own state/status/ack/vehicle (recon: + target) topics; they read
    all states, statuses and target estimates and the commands addressed to them; only the ground station
    publishes commands, and it reads everything of the swarm."""
    p = swarm_prefix(swarm)
    lines = ["# generated by encircle.comms.broker", ""]
    for a in agents:
        i = a.agent_id
        lines += [
            f"user {agent_username(i)}",
            f"topic write {p}/state/{i}",
            f"topic write {p}/status/{i}",
            f"topic write {p}/ack/{i}",
            f"topic write {p}/vehicle/{i}",
        ]
        if a.role == Role.RECON:
            lines.append(f"topic write {p}/target/{i}")
        lines += [
            f"topic read {p}/state/+",
            f"topic read {p}/status/+",
            f"topic read {p}/target/+",
            f"topic read {p}/cmd/agent/{i}",
            f"topic read {p}/cmd/all",
        ]
        if a.group is not None:
            lines.append(f"topic read {p}/cmd/group/{a.group}")
        lines.append("")
    if ground_station:
        # the ground station publishes commands and its heartbeat status (reserved id MAX_AGENT_ID)
        lines += [
            f"user {GROUND_STATION_USER}",
            f"topic read {p}/#",
            f"topic write {p}/cmd/#",
            f"topic write {p}/status/{MAX_AGENT_ID}",
            "",
        ]
    return "\n".join(lines)


def pbkdf2_hash(password: str, iterations: int = 101) -> str:
    """The ``$7$`` (PBKDF2-SHA512) hash format of mosquitto >= 2.0's password file."""
    salt = secrets.token_bytes(12)
    dk = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(dk).decode()}"


def write_password_file(path: Path, credentials: Mapping[str, str], use_binary: bool | None = None) -> str:
    """Write a hashed password file; returns which hasher was used ('mosquitto_passwd' or 'hashlib')."""
    binary = shutil.which("mosquitto_passwd")
    if use_binary is None:
        use_binary = binary is not None
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        for user, pw in credentials.items():
            if ":" in user or "\n" in user or "\n" in pw:
                raise ValueError(f"bad user name or password for {user!r}")
            f.write(f"{user}:{pw if use_binary else pbkdf2_hash(pw)}\n")
    if use_binary:
        if binary is None:
            raise MosquittoNotFound("mosquitto_passwd is not on PATH; install it with `apt-get install mosquitto`")
        r = subprocess.run([binary, "-U", str(path)], capture_output=True, text=True, timeout=30)
        if r.returncode != 0:
            path.unlink(missing_ok=True)
            raise BrokerError(f"mosquitto_passwd -U failed: {r.stderr or r.stdout}")
        return "mosquitto_passwd"
    return "hashlib"


_OPENSSL_CNF = """\
[req]
distinguished_name = dn
prompt = no
[dn]
CN = {cn}
[v3_ca]
basicConstraints = critical,CA:TRUE
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
[v3_server]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature,keyEncipherment
extendedKeyUsage = serverAuth
subjectAltName = IP:127.0.0.1,DNS:localhost
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid,issuer
"""


def make_tls_files(directory: Path, days: int = 30, key_dir: Path | None = None) -> dict[str, Path]:
    """A fresh CA and a server certificate for 127.0.0.1/localhost, with the ``openssl`` CLI. The server
    key goes to ``key_dir`` (default ``directory``); the CA key is deleted once the certificate is signed
    (nobody signs anything else with it)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise BrokerError("openssl is not on PATH (needed for TLS); install it with `apt-get install openssl`")
    d = Path(directory)
    k = Path(key_dir) if key_dir is not None else d
    files = {"ca_cert": d / "ca.crt", "ca_key": k / "ca.key", "server_cert": d / "server.crt", "server_key": k / "server.key"}
    ca_cnf, srv_cnf, csr = d / "ca.cnf", d / "server.cnf", d / "server.csr"
    ca_cnf.write_text(_OPENSSL_CNF.format(cn="encircle test CA"))
    srv_cnf.write_text(_OPENSSL_CNF.format(cn="localhost"))
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    steps = [
        [
            openssl,
            "req",
            "-x509",
            *ec,
            "-keyout",
            str(files["ca_key"]),
            "-out",
            str(files["ca_cert"]),
            "-days",
            str(days),
            "-config",
            str(ca_cnf),
            "-extensions",
            "v3_ca",
        ],
        [openssl, "req", *ec, "-keyout", str(files["server_key"]), "-out", str(csr), "-config", str(srv_cnf)],
        [
            openssl,
            "x509",
            "-req",
            "-in",
            str(csr),
            "-CA",
            str(files["ca_cert"]),
            "-CAkey",
            str(files["ca_key"]),
            "-set_serial",
            str(secrets.randbits(63)),
            "-out",
            str(files["server_cert"]),
            "-days",
            str(days),
            "-extfile",
            str(srv_cnf),
            "-extensions",
            "v3_server",
        ],
    ]
    for cmd in steps:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        if r.returncode != 0:
            raise BrokerError(f"{' '.join(cmd[:3])} failed: {r.stderr.strip()}")
    os.chmod(files["server_key"], 0o600)
    for f in (ca_cnf, srv_cnf, csr, files.pop("ca_key")):
        f.unlink(missing_ok=True)
    return files


@dataclass
class BrokerSetup:
    """What ``generate_swarm_config`` wrote; everything a broker and its clients need."""

    directory: Path
    conf_path: Path
    port: int
    host: str = "127.0.0.1"
    swarm: str | None = None
    secure: bool = False
    credentials: dict[str, str] = field(default_factory=dict)
    agents: list[AgentSpec] = field(default_factory=list)
    passwd_path: Path | None = None
    acl_path: Path | None = None
    ca_cert: Path | None = None
    hasher: str | None = None
    #: where the clear-text secrets are (``credentials.json``, ``server.key``): ``directory`` unless given
    secrets_dir: Path | None = None
    credentials_path: Path | None = None
    limits: BrokerLimits = field(default_factory=BrokerLimits)

    def password(self, agent_id: int | None = None) -> str:
        """Password of an agent (``None``: the ground station)."""
        return self.credentials[GROUND_STATION_USER if agent_id is None else agent_username(agent_id)]


def _conf_text(
    port: int,
    host: str,
    secure: bool,
    passwd: Path | None,
    acl: Path | None,
    tls: Mapping[str, Path] | None,
    log_types: Iterable[str],
    limits: BrokerLimits | None = None,
) -> str:
    lines = [
        "# generated by encircle.comms.broker",
        "per_listener_settings false",
        "persistence false",
        # when started as root, mosquitto drops privileges to `user`; keep the current user so it can
        # still read the 0600 files written here
        f"user {getpass.getuser()}",
        "log_dest stderr",
        *[f"log_type {t}" for t in log_types],
        "set_tcp_nodelay true",
        *(limits.conf_lines() if limits is not None else []),
    ]
    if secure:
        lines += ["allow_anonymous false", f"password_file {passwd}", f"acl_file {acl}"]
    else:
        lines += ["allow_anonymous true"]
    lines += ["", f"listener {port} {host}", "protocol mqtt"]
    if limits is not None and limits.max_connections >= 0:
        lines += [f"max_connections {limits.max_connections}"]
    if secure:
        lines += ["use_username_as_clientid true"]
    if tls:
        lines += [
            f"cafile {tls['ca_cert']}",
            f"certfile {tls['server_cert']}",
            f"keyfile {tls['server_key']}",
            "tls_version tlsv1.2",
        ]
    return "\n".join(lines) + "\n"


def generate_swarm_config(
    directory: str | os.PathLike,
    swarm: str,
    agents: Iterable[AgentSpec] | Mapping[int, str | Role],
    *,
    port: int | None = None,
    host: str = "127.0.0.1",
    secure: bool = True,
    tls: bool = False,
    ground_station: bool = True,
    log_types: Iterable[str] = ("error", "warning", "notice"),
    use_mosquitto_passwd: bool | None = None,
    secrets_dir: str | os.PathLike | None = None,
    credentials: Mapping[str, str] | None = None,
    limits: BrokerLimits | None = None,
) -> BrokerSetup:
    """Write mosquitto.conf (+ passwd, acl, TLS certificates) for a swarm into ``directory`` and the
    secrets (credentials.json, server.key) into ``secrets_dir`` (default ``directory``; pass a
    ``private_runtime_dir()`` to keep ``directory`` free of clear-text secrets).

    ``agents``: ``AgentSpec``s, or a mapping agent id -> role ('hunter' / 'recon').
    ``port=None`` picks a free loopback port now. ``credentials``: user name -> password given by the user
    (missing users get a random one). ``limits``: resource bounds (default ``BrokerLimits()``, with
    ``max_connections`` from the number of clients).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    sd = Path(secrets_dir) if secrets_dir is not None else d
    sd.mkdir(parents=True, exist_ok=True, mode=0o700)
    specs = _normalize_agents(agents)
    port = free_port(host) if port is None else int(port)
    if limits is None:
        limits = BrokerLimits(max_connections=swarm_connection_limit(len(specs) + 1))
    setup = BrokerSetup(d, d / "mosquitto.conf", port, host, swarm, secure, agents=specs, secrets_dir=sd, limits=limits)
    swarm_prefix(swarm)  # validates the name
    if secure:
        users = [agent_username(a.agent_id) for a in specs] + ([GROUND_STATION_USER] if ground_station else [])
        given = dict(credentials or {})
        setup.credentials = {u: given.get(u) or secrets.token_urlsafe(24) for u in users}
        setup.passwd_path, setup.acl_path = d / "passwd", d / "acl"
        setup.hasher = write_password_file(setup.passwd_path, setup.credentials, use_mosquitto_passwd)
        setup.acl_path.write_text(acl_text(swarm, specs, ground_station))
        os.chmod(setup.acl_path, 0o600)
        setup.credentials_path = sd / "credentials.json"
        fd = os.open(setup.credentials_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(setup.credentials, f, indent=1)
    tls_files = make_tls_files(d, key_dir=sd) if tls else None
    if tls_files:
        setup.ca_cert = tls_files["ca_cert"]
    setup.conf_path.write_text(_conf_text(port, host, secure, setup.passwd_path, setup.acl_path, tls_files, log_types, limits))
    return setup


# --------------------------------------------------------------------------------------------- process

_LIVE: weakref.WeakSet[MosquittoBroker] = weakref.WeakSet()


def _stop_all() -> None:
    for b in list(_LIVE):
        b.stop()


atexit.register(_stop_all)


def _terminate(proc: subprocess.Popen | None, timeout: float) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout)


class MosquittoBroker:
    """A mosquitto child process for ``setup`` (default: an open, anonymous broker on a free port in a
    temporary directory). Use as a context manager; ``stop()``/``start()`` keep the port."""

    def __init__(self, setup: BrokerSetup | None = None, *, startup_timeout_s: float = 5.0, limits: BrokerLimits | None = None):
        """``limits`` applies to the default (``setup=None``) broker only; ``None``: mosquitto's defaults."""
        self._binary = find_mosquitto()
        self._tmp = None
        if setup is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="encircle-mosquitto-")
            d = Path(self._tmp.name)
            port = free_port()
            conf = d / "mosquitto.conf"
            conf.write_text(_conf_text(port, "127.0.0.1", False, None, None, None, ("error", "warning"), limits))
            setup = BrokerSetup(d, conf, port)
        self.setup = setup
        self.startup_timeout_s = startup_timeout_s
        self.log_path = setup.directory / "mosquitto.log"
        self._proc: subprocess.Popen | None = None
        self._finalizer = weakref.finalize(self, MosquittoBroker._finalize, [None], self._tmp)
        _LIVE.add(self)

    @staticmethod
    def _finalize(box, tmp) -> None:  # must not reference self
        _terminate(box[0], 2.0)
        if tmp is not None:
            tmp.cleanup()

    @property
    def host(self) -> str:
        return self.setup.host

    @property
    def port(self) -> int:
        return self.setup.port

    @property
    def pid(self) -> int | None:
        proc = self._proc
        return proc.pid if proc is not None and proc.poll() is None else None  # as `running`

    @property
    def process(self) -> subprocess.Popen | None:
        """The mosquitto process of the last ``start()`` (running or not); None before the first."""
        return self._proc

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> MosquittoBroker:
        if self.running:
            return self
        with open(self.log_path, "ab") as log:
            self._proc = subprocess.Popen(  # dies with this process, however it dies (encircle.procs)
                [self._binary, "-c", str(self.setup.conf_path)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                **child_popen_kwargs(),
            )
        self._finalizer.detach()
        self._finalizer = weakref.finalize(self, MosquittoBroker._finalize, [self._proc], self._tmp)
        deadline = time.monotonic() + self.startup_timeout_s
        while True:
            if self._proc.poll() is not None:
                raise BrokerError(f"mosquitto exited with {self._proc.returncode}: {self.log_tail()}")
            try:
                with socket.create_connection((self.host, self.port), timeout=0.2):
                    return self
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise BrokerError(
                    f"mosquitto did not listen on {self.host}:{self.port} within {self.startup_timeout_s} s: {self.log_tail()}"
                )
            time.sleep(0.01)

    def stop(self, timeout_s: float = 3.0) -> None:
        _terminate(self._proc, timeout_s)

    def kill(self) -> None:
        """Stop abruptly (SIGKILL), as a crash would."""
        proc = self._proc
        if proc is not None and proc.poll() is None:  # as `running`
            proc.kill()
            proc.wait(3.0)

    def log_tail(self, n: int = 2000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def close(self) -> None:
        self.stop()
        self._finalizer()
        _LIVE.discard(self)

    def __enter__(self) -> MosquittoBroker:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

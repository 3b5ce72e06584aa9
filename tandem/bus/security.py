"""Who may join a cell's bus and what each identity may publish: Zenoh's own authentication and access control.

Every process of a cell has an identity: `coordinator` (the router's own session, in the `tandem run`
process), `r1`, `r2` (the robot daemons), `sim` (the simulated cell: world, tracker, emulated bases), `tracker`
(a hardware tracker bridge) and `operator` (a person's tools: an e-stop, a viewer). The router authenticates
each connecting session (user/password, or a TLS client certificate whose common name is the identity) and
filters every message by identity (`cell_access_control`):

- everyone may read the cell, and report events and e-stop it on its own identity's keys;
- only the coordinator sends schedules, plans and estimates (it is the router: nothing remote may publish them);
- only daemon rX publishes its reports under `robot/rX/` (commands sent, status, serial traffic, its clock);
- only the tracker source publishes frames.

An e-stop goes out on `estop/<identity>` and an event on `events/<identity>`, keys only that identity may publish
on, so their recorded source is the authenticated one. A sim run makes fresh per-run passwords
(`RunCredentials`); its children read theirs from a file named in `TANDEM_BUS_CREDENTIALS` (never on a command
line). A hardware cell uses mutual TLS with one certificate per process, made by `tandem keys`.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from messages.keys import COORDINATOR, DEFAULT_ROBOT_IDS, OPERATOR, PROCESSES, SIM, TRACKER, CellKeys
from tandem.errors import UsageError

CREDENTIALS_ENV = "TANDEM_BUS_CREDENTIALS"
"""Environment variable naming where a child's credentials are (JSON {"user", "password"}): `fd:N`, a pipe its
parent wrote them into (what `tandem run` does: no file holds them), or a file of mode 0600."""

KEYS_ENV = "TANDEM_BUS_KEYS"
"""Environment variable naming the cell's certificate directory (`tandem keys`), for a hardware run's children."""


def cell_identities(robot_ids: tuple[str, ...] = DEFAULT_ROBOT_IDS) -> tuple[str, ...]:
    """Every identity of a cell with these robots: the coordinator, each robot, the sim cell, tracker, operator."""
    return (COORDINATOR, *robot_ids, SIM, TRACKER, OPERATOR)


IDENTITIES = cell_identities()
"""Every identity of a cell with the default robots (`tandem keys` makes their certificates)."""
ROBOT_LEAVES = ("cmd", "status", "serial", "clock")
"""What daemon rX publishes under `robot/rX/` (besides its liveliness token)."""


class SecurityError(UsageError, ValueError):
    """Credentials or certificates that cannot be used (missing, unreadable, too open, malformed)."""


@dataclass(frozen=True)
class Credentials:
    """One identity's user name and password."""

    user: str
    password: str


@dataclass(frozen=True)
class TlsFiles:
    """A process's certificate, key and the cell's certificate authority (PEM files)."""

    ca: Path
    cert: Path
    key: Path


@dataclass(frozen=True)
class BusSecurity:
    """How a session proves who it is, and (for the router) whom it admits and what they may do.

    Attributes:
        credentials: user/password this session presents (a client).
        dictionary_file: `user:password` lines the router admits (user/password authentication).
        tls: certificate files for TLS endpoints (`tls/host:port`); the router then requires client certificates.
        access_control: Zenoh's `access_control` configuration (the router's).
    """

    credentials: Credentials | None = None
    dictionary_file: Path | None = None
    tls: TlsFiles | None = None
    access_control: dict[str, Any] | None = None

    def insert_into(self, cfg: Any) -> None:
        """Write this into a `zenoh.Config`."""
        if self.credentials is not None:
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(self.credentials.user))
            cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(self.credentials.password))
        if self.dictionary_file is not None:
            cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.dictionary_file)))
        if self.tls is not None:
            t = self.tls
            for key, value in (
                ("root_ca_certificate", t.ca),
                ("listen_certificate", t.cert),
                ("listen_private_key", t.key),
                ("connect_certificate", t.cert),
                ("connect_private_key", t.key),
            ):
                cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
            cfg.insert_json5("transport/link/tls/enable_mtls", "true")
        if self.access_control is not None:
            cfg.insert_json5("access_control", json.dumps(self.access_control))


def _rule(rule_id: str, messages: Sequence[str], flows: Sequence[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "messages": list(messages),
        "flows": list(flows),
        "key_exprs": list(keys),
    }


def writable_keys(keys: CellKeys, identity: str) -> list[str]:
    """The keys `identity` may publish on (besides its own e-stop and the events every process reports)."""
    if identity not in PROCESSES:  # a robot: every identity of a cell that is not one of its other processes
        # What a daemon reports, not its schedule: that is the coordinator's to send.
        return [keys.robot(identity, leaf) for leaf in ROBOT_LEAVES]
    if identity == SIM:
        return [keys.tracker_frame, keys.sim_contacts]
    if identity == TRACKER:
        return [keys.tracker_frame]
    return []


def liveliness_keys(keys: CellKeys, identity: str) -> list[str]:
    """The liveliness tokens `identity` may declare."""
    if identity not in PROCESSES:
        return [keys.robot(identity, "alive")]
    if identity in (SIM, TRACKER):
        return [keys.tracker_alive]
    return []


def cell_access_control(keys: CellKeys, subjects: dict[str, dict[str, list[str]]]) -> dict[str, Any]:
    """The router's access control for one cell: default deny, reading for every identity, writing by identity.

    Args:
        keys: the cell's keys.
        subjects: per identity, how the router recognises it: `{"usernames": [...]}` or
            `{"cert_common_names": [...]}`.
    """
    root = keys.all
    # Declarations travel both ways: a client learns from the router's egress declarations where its puts are
    # wanted, and publishes nothing a subscriber has not asked for.
    read = _rule(
        "read",
        ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query", "reply"],
        ["ingress", "egress"],
        [root],
    )
    deliver = _rule("deliver", ["put", "delete", "liveliness_token"], ["egress"], [root])
    rules = [read, deliver]
    policies = []
    subject_list = []
    for identity, match in subjects.items():
        subject_list.append({"id": identity, **match})
        writes = [*writable_keys(keys, identity), keys.events_from(identity), keys.estop_from(identity)]
        rules.append(_rule(f"write {identity}", ["put"], ["ingress"], writes))
        granted = ["read", "deliver", f"write {identity}"]
        tokens = liveliness_keys(keys, identity)
        if tokens:
            rules.append(_rule(f"alive {identity}", ["liveliness_token"], ["ingress"], tokens))
            granted.append(f"alive {identity}")
        policies.append({"id": identity, "rules": granted, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subject_list,
        "policies": policies,
    }


@dataclass(frozen=True)
class RunCredentials:
    """Fresh user/password pairs for one sim run's processes, in a private directory that goes with the run.

    Attributes:
        directory: the run's private directory (mode 0700).
        dictionary_file: what the router admits.
        passwords: per identity.
    """

    directory: Path
    dictionary_file: Path
    passwords: dict[str, str]

    @classmethod
    def create(cls, identities: Sequence[str] = IDENTITIES, parent: Path | None = None) -> RunCredentials:
        """New random passwords (256 bits each) for `identities`, in a new directory under `parent` (the
        system's temporary directory by default); first removes what runs killed before their clean-up left
        there (`remove_stale_runs`)."""
        remove_stale_runs(parent)
        directory = Path(tempfile.mkdtemp(prefix=RUN_DIR_PREFIX, dir=parent))  # mkdtemp makes it 0700
        _write_private(directory / _OWNER, json.dumps(_process_identity(os.getpid())))
        passwords = {identity: secrets.token_urlsafe(32) for identity in identities}
        dictionary = directory / "users"
        _write_private(dictionary, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
        return cls(directory, dictionary, passwords)

    def credentials(self, identity: str) -> Credentials:
        """`identity`'s user and password."""
        return Credentials(identity, self.passwords[identity])

    def secret_for(self, identity: str) -> bytes:
        """`identity`'s credentials as its process reads them (`credentials_from_environment`), for a pipe: a
        child is handed its own and nothing else, and no file holds them for another process of the same user to
        read (the router's dictionary is deleted once the router has read it: `forget_dictionary`)."""
        return json.dumps({"user": identity, "password": self.passwords[identity]}).encode()

    def forget_dictionary(self) -> None:
        """Delete the router's dictionary (Zenoh reads it when the router opens; nothing reads it after)."""
        self.dictionary_file.unlink(missing_ok=True)

    def router_security(self, keys: CellKeys) -> BusSecurity:
        """The router's side: admit these users, each with its identity's rights."""
        subjects = {identity: {"usernames": [identity]} for identity in self.passwords}
        return BusSecurity(dictionary_file=self.dictionary_file, access_control=cell_access_control(keys, subjects))

    def remove(self) -> None:
        """Delete the directory and everything in it."""
        for path in self.directory.iterdir():
            path.unlink(missing_ok=True)
        self.directory.rmdir()


RUN_DIR_PREFIX = "tandem-run-"
_OWNER = "owner"


def _process_identity(pid: int) -> dict[str, int] | None:
    """A process as (pid, its start time in clock ticks since boot), so a reused pid is not mistaken for it;
    None when no such process runs (or off Linux, where the start time is not read: then the pid alone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return {"pid": pid, "start": int(fields[19])}
    except FileNotFoundError:
        return None
    except (OSError, IndexError, ValueError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return {"pid": pid, "start": -1}


def remove_stale_runs(parent: Path | None = None) -> list[Path]:
    """Delete the credentials directories under `parent` whose run no longer exists (a `tandem run` killed
    by SIGKILL cannot delete its own); returns them. Only this user's directories that name their owner are
    touched; one whose owner cannot be read is left as it is."""
    removed: list[Path] = []
    base = Path(parent) if parent is not None else Path(tempfile.gettempdir())
    for directory in base.glob(f"{RUN_DIR_PREFIX}*"):
        try:
            info = directory.lstat()
            if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
                continue
            owner = json.loads((directory / _OWNER).read_text(encoding="utf-8"))
            pid, start = int(owner["pid"]), int(owner["start"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        alive = _process_identity(pid)
        if alive is not None and (start < 0 or alive["start"] in (start, -1)):
            continue
        for path in directory.iterdir():
            path.unlink(missing_ok=True)
        directory.rmdir()
        removed.append(directory)
    return removed


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def credentials_from_environment(environ: dict[str, str] | None = None) -> Credentials | None:
    """The credentials a run handed this process (`TANDEM_BUS_CREDENTIALS`), or None when started by hand.

    Raises:
        SecurityError: the file is missing, readable by others, or not {"user": str, "password": str}.
    """
    env = os.environ if environ is None else environ
    name = env.get(CREDENTIALS_ENV)
    if not name:
        return None
    if name.startswith("fd:"):
        return _credentials_from_pipe(name)
    path = Path(name)
    try:
        mode = path.stat().st_mode
        if not stat.S_ISREG(mode):
            # A FIFO would block the read until someone writes (past SIGTERM); a directory is not a file either.
            msg = f"{path}: credentials must be a regular file (this is a {_file_kind(mode)})"
            raise SecurityError(msg)
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            msg = f"{path}: credentials must be readable by their owner only (mode {stat.filemode(mode)})"
            raise SecurityError(msg)
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        msg = f"{path}: cannot read the bus credentials ({err.strerror or err})"
        raise SecurityError(msg) from err
    except ValueError as err:
        msg = f"{path}: the bus credentials are not JSON ({err})"
        raise SecurityError(msg) from err
    return _credentials_of(str(path), data)


def _credentials_of(where: str, data: object) -> Credentials:
    """`data` as credentials: {"user": str, "password": str}.

    Raises:
        SecurityError: anything else, naming `where` it came from.
    """
    if not (isinstance(data, dict) and isinstance(data.get("user"), str) and isinstance(data.get("password"), str)):
        msg = f'{where}: expected {{"user": "...", "password": "..."}}'
        raise SecurityError(msg)
    return Credentials(data["user"], data["password"])


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISFIFO, "FIFO"), (stat.S_ISDIR, "directory"), (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "device"))
    return next((name for test, name in kinds if test(mode)), "special file")


_FROM_PIPE: dict[str, Credentials] = {}


def _credentials_from_pipe(name: str) -> Credentials:
    """The credentials in the pipe `fd:N`, read once (to its end) and kept: the pipe is gone after the first read.

    Raises:
        SecurityError: not a readable pipe, or not {"user": str, "password": str}.
    """
    if name in _FROM_PIPE:
        return _FROM_PIPE[name]
    try:
        fd = int(name.removeprefix("fd:"))
        if not stat.S_ISFIFO(os.fstat(fd).st_mode):
            msg = f"{CREDENTIALS_ENV}={name}: not a pipe"
            raise SecurityError(msg)
        chunks = []
        while chunk := os.read(fd, 4096):
            chunks.append(chunk)
            if sum(map(len, chunks)) > 65536:
                msg = f"{CREDENTIALS_ENV}={name}: more than 64 KiB, not credentials"
                raise SecurityError(msg)
        os.close(fd)
        data = json.loads(b"".join(chunks))
    except (OSError, ValueError) as err:
        msg = f"{CREDENTIALS_ENV}={name}: cannot read the bus credentials ({err})"
        raise SecurityError(msg) from err
    _FROM_PIPE[name] = _credentials_of(f"{CREDENTIALS_ENV}={name}", data)
    return _FROM_PIPE[name]


def is_loopback(endpoint: str) -> bool:
    """`endpoint` (`tcp/HOST:PORT`, `tls/…`) listens on loopback only."""
    host = endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "::1", "localhost")


def check_listen(endpoints: Sequence[str], authenticated: bool, insecure: bool, how: str) -> None:
    """Refuse to listen off loopback without authentication (anyone who reaches the port could drive a robot).

    Args:
        endpoints: where the session would listen.
        authenticated: the session requires credentials or certificates.
        insecure: the user asked for an open bus (an isolated network).
        how: what to do instead, for the message.

    Raises:
        SecurityError: an exposed endpoint, unauthenticated and not `insecure`.
    """
    exposed = [e for e in endpoints if not is_loopback(e)]
    if exposed and not authenticated and not insecure:
        msg = (
            f"refusing to listen on {exposed[0]} without authentication: anyone who reaches it could drive the "
            f"robots. {how}, or pass --insecure on an isolated network"
        )
        raise SecurityError(msg)

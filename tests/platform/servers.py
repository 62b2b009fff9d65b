"""Start a platform script as a server process on free local ports, and stop it by its PID."""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent  # the venv's ray and mlflow


_PORT_FLOOR = 20_000  # above Ray's worker ports (10002-19999) and its fixed defaults
_handed_out: set[int] = set()


@functools.cache
def ephemeral_floor() -> int:
    """The lowest port the kernel hands out for ``bind(0)`` and outgoing connections (read once)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32_768  # Linux's default


def free_port() -> int:
    """A port nothing holds, below the kernel's ephemeral range and never handed out twice in
    this process. A port from ``bind(0)`` is not enough: Ray picks its own unpinned ports (the
    runtime-env and metrics agents) at random in that range once the port is released, and a CI
    run's head gave its runtime-env agent the very port its job agent had been told to take
    (dashboard_agent.log: "address already in use", then "No available agent to submit job")."""
    # a kernel range reaching below 21000 leaves no port Ray cannot pick: keep 1000 to draw from
    ceiling = max(min(ephemeral_floor(), 32_768), _PORT_FLOOR + 1000)
    for _ in range(1000):
        port = random.randrange(_PORT_FLOOR, ceiling)
        if port in _handed_out:
            continue
        with socket.socket() as s:
            try:
                s.bind(("", port))  # every interface: a node on the interface address binds there
            except OSError:
                continue
        _handed_out.add(port)
        return port
    raise RuntimeError(f"no free port in [{_PORT_FLOOR}, {ceiling})")


def wait_for_port(port: int, process: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited early with code {process.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


@contextlib.contextmanager
def serving(
    script: str, env: dict, port: int, log: Path, *, timeout: float = 120, group_first: bool = False
) -> Iterator[subprocess.Popen]:
    """``platform/<script>`` running until the block ends, once ``port`` accepts connections,
    then stopped by its PID (:func:`stop`); never ``ray stop``."""
    with open(log, "w") as out:
        process = subprocess.Popen(
            ["bash", str(ROOT / "platform" / script)],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_for_port(port, process, timeout)
        yield process
    finally:
        stop(process, group_first=group_first)


def stop(process: subprocess.Popen, *, group_first: bool = False, grace: float = 30) -> None:
    """SIGTERM to the server process, then to whatever is left of its process group, then
    SIGKILL, each after up to ``grace`` seconds. ``group_first`` skips the first: the whole group
    at once. Measured here: ``ray start --block`` tears its node down in 2 s when signalled alone,
    34 s when its processes are signalled with it; ``mlflow server`` stops in 1.4 s with its
    group, 8.6 s alone."""
    if not group_first:
        process.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=grace)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not group_alive(process.pid):
            break
        os.killpg(process.pid, sig)
        deadline = time.monotonic() + grace
        while group_alive(process.pid) and time.monotonic() < deadline:
            process.poll()  # reap the leader, else its zombie keeps the group alive
            time.sleep(0.2)
    process.wait()


def group_alive(pgid: int) -> bool:
    """Whether a process of group ``pgid`` still runs (zombies do not count: in a container
    nothing may reap orphans)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            return True
    return False


def mlflow_env(port: int, store: str, artifacts: Path) -> dict[str, str]:
    """The environment of ``platform/start_mlflow_server.sh`` on ``port`` for ``store``."""
    return {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
        "MLFLOW_PORT": str(port),
        "MLFLOW_BACKEND_STORE_URI": store,
        "MLFLOW_ARTIFACTS_DESTINATION": str(artifacts),
    }


def ray_cli(env: dict, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    address = f"http://127.0.0.1:{env['RAY_DASHBOARD_PORT']}"
    return subprocess.run(
        [str(BIN / "ray"), "job", *args[:1], "--address", address, *args[1:]],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def submit(env: dict, *args: str) -> subprocess.CompletedProcess:
    """``ray job submit``, retried while the head's job agent is still starting (the dashboard
    answers before the agent registers: "No available agent to submit job")."""
    for _ in range(20):
        result = ray_cli(env, "submit", *args)
        if "No available agent" not in result.stdout + result.stderr:
            return result
        time.sleep(3)
    return result


def head_env(tmp: Path, num_cpus: int, node_ip: str = "127.0.0.1") -> dict[str, str]:
    """The environment of ``platform/start_ray_head.sh`` on free ports, its token in ``tmp``, and
    of the clients that talk to its GCS: for a head on loopback, with Ray's "cluster mode" off
    (else a client turns ``127.0.0.1:<port>`` into the interface's address, where nothing listens;
    platform/README.md)."""
    env = {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",  # jobs run on the head's Python
        "RAY_AUTH_TOKEN_PATH": str(tmp / "auth_token"),
        "RAY_HEAD_PORT": str(free_port()),
        "RAY_DASHBOARD_PORT": str(free_port()),
        "RAY_CLIENT_SERVER_PORT": str(free_port()),
        "RAY_DASHBOARD_AGENT_LISTEN_PORT": str(free_port()),  # the test session's own Ray holds 52365
        "RAY_NUM_CPUS": str(num_cpus),
        "RAY_NODE_IP": node_ip,
    }
    env.pop("RAY_ADDRESS", None)
    if node_ip == "127.0.0.1":
        env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    return env


def interface_address() -> str:
    """This machine's address on its default route (a UDP socket's own end: nothing is sent)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("8.8.8.8", 80))  # as Ray finds its node IP; no packet leaves
            return s.getsockname()[0]
    except OSError:  # no default route
        return socket.gethostbyname(socket.gethostname())


def ray_status(env: dict, **overrides: str) -> subprocess.CompletedProcess:
    """``ray status`` against the head of ``env`` (with ``overrides`` of its environment)."""
    return subprocess.run(
        [str(BIN / "ray"), "status", f"--address={env['RAY_NODE_IP']}:{env['RAY_HEAD_PORT']}"],
        env={**env, **overrides},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def listening_sockets(session: int) -> list[tuple[str, str, int]]:
    """(process name, address, port) of every listening TCP socket of the processes of
    ``session``, as ``ss -ltnp`` lists them."""
    found = []
    for conn in psutil.net_connections(kind="tcp"):
        if conn.status != psutil.CONN_LISTEN or conn.pid is None:
            continue
        with contextlib.suppress(psutil.Error, ProcessLookupError):
            if os.getsid(conn.pid) == session:
                found.append((psutil.Process(conn.pid).name(), conn.laddr.ip, conn.laddr.port))
    return sorted(found)


def is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    return (getattr(ip, "ipv4_mapped", None) or ip).is_loopback  # ::ffff:127.0.0.1 too


def ray_sockets(session: int, *, timeout: float = 120, settle: float = 3) -> list[tuple[str, str, int]]:
    """The listening sockets of ``session`` once a Ray node of it is up: its GCS and raylet
    listen, and ``settle`` seconds more for the agents' own servers (they follow within a
    second)."""
    deadline = time.monotonic() + timeout
    while not {"gcs_server", "raylet"} <= {name for name, _, _ in listening_sockets(session)}:
        assert time.monotonic() < deadline, f"no Ray node of session {session} listens: {listening_sockets(session)}"
        time.sleep(0.5)
    time.sleep(settle)
    return listening_sockets(session)


def assert_loopback_only(sockets: list[tuple[str, str, int]]) -> None:
    exposed = [s for s in sockets if not is_loopback(s[1])]
    assert not exposed, f"listening beyond loopback: {exposed}"

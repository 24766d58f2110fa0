"""Infrastructure a fault test may break: its own Redis and PostgreSQL servers on free ports, and
its own RabbitMQ vhost and user. The machine's servers are never stopped or reconfigured.

- ``OwnRedis``: ``redis-server`` without persistence (a restart loses every key, as a restart
  without AOF/RDB does in production); ``stop`` and ``start`` keep the port.
- ``OwnPostgres``: ``initdb`` into the test's folder and ``pg_ctl`` on a free port (as the
  ``postgres`` user when the test runs as root: the server refuses root); ``stop`` and ``start``
  keep the data and the port.
- ``OwnVhost``: a RabbitMQ vhost and user made with ``rabbitmqctl``; ``revoke`` takes the user's
  permissions away (``set_permissions`` to nothing) and closes the vhost's connections, ``grant``
  gives them back.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import redis

# The reconciler sweeps fast in these tests, so a stranded job is found within seconds. The grace
# period still covers a worker's first delivery (its imports and set-up come before the claim).
GRACE_S = 8.0
FAST_RECONCILER = {
    "reconcile_interval_s": 0.3,
    "queued_grace_s": GRACE_S,
    "lease_timeout_s": 3.0,
    "max_requeues": 3,
}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_port(port: int, up: bool, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                if up:
                    return
        except OSError:
            if not up:
                return
        time.sleep(0.05)
    raise TimeoutError(f"port {port} did not go {'up' if up else 'down'} within {timeout_s} s")


class OwnRedis:
    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.dir = tmp / f"redis-{self.port}"
        self.dir.mkdir(parents=True)
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> OwnRedis:
        cmd = [
            shutil.which("redis-server") or "redis-server", "--port", str(self.port), "--bind", "127.0.0.1",
            "--save", "", "--appendonly", "no", "--dir", str(self.dir),
        ]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 20
        while True:
            try:
                redis.Redis.from_url(self.url, socket_timeout=0.5).ping()
                return self
            except redis.exceptions.ConnectionError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        _wait_port(self.port, up=False)


class OwnPostgres:
    def __init__(self) -> None:
        self.port = free_port()
        # Outside pytest's folder, which only root may enter: the server runs as ``postgres``.
        self.data = Path(tempfile.mkdtemp(prefix=f"websynth-pg-{self.port}-")) / "data"
        self.user = "postgres" if os.geteuid() == 0 else None
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str) -> None:
        cmd = list(args)
        if self.user:
            cmd = ["runuser", "-u", self.user, "--", *cmd]
        done = subprocess.run(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120, check=False
        )
        if done.returncode:
            raise RuntimeError(f"{' '.join(args)} failed: {done.stderr.decode(errors='replace')[-2000:]}")

    def init(self) -> OwnPostgres:
        self.data.mkdir()
        if self.user:
            entry = pwd.getpwnam(self.user)
            os.chown(self.data, entry.pw_uid, entry.pw_gid)
            os.chmod(self.data.parent, 0o755)
        self._run("initdb", "-D", str(self.data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
        return self.start()

    def start(self) -> OwnPostgres:
        opts = f"-p {self.port} -c listen_addresses=127.0.0.1 -c fsync=off -k /tmp"
        self._run("pg_ctl", "-D", str(self.data), "-o", opts, "-l", str(self.data / "log"), "-w", "start")
        return self

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop")
        _wait_port(self.port, up=False)

    def destroy(self) -> None:
        with contextlib.suppress(subprocess.CalledProcessError, subprocess.TimeoutExpired):
            self.stop()
        shutil.rmtree(self.data, ignore_errors=True)


def _rabbitmqctl(*args: str) -> None:
    subprocess.run(
        ["rabbitmqctl", "-q", *args],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        timeout=60,
    )


class OwnVhost:
    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:10]
        self.vhost, self.user, self.password = f"websynth-test-{tag}", f"websynth-test-{tag}", tag
        self.url = f"amqp://{self.user}:{self.password}@127.0.0.1:5672/{self.vhost}"

    def create(self) -> OwnVhost:
        _rabbitmqctl("add_vhost", self.vhost)
        _rabbitmqctl("add_user", self.user, self.password)
        self.grant()
        return self

    def grant(self) -> None:
        _rabbitmqctl("set_permissions", "-p", self.vhost, self.user, ".*", ".*", ".*")

    def revoke(self) -> None:
        """Take the permissions away and close the vhost's connections: RabbitMQ caches access
        checks per channel, so a change "may only take effect when the user reconnects" (its
        access-control docs); a real revocation meets clients that reconnect."""
        _rabbitmqctl("set_permissions", "-p", self.vhost, self.user, "^$", "^$", "^$")
        _rabbitmqctl("close_all_connections", "--vhost", self.vhost, "permissions revoked by the test")

    def delete(self) -> None:
        for args in (("delete_vhost", self.vhost), ("delete_user", self.user)):
            with contextlib.suppress(subprocess.CalledProcessError):
                _rabbitmqctl(*args)

"""Shared helpers of the sitl and fly tests: free ports, the virtual vehicle in
a subprocess, a pose-stream monitor."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import threading
import time

from helpers import CLI, free_port, run_cli
from helpers import cli_env as env

from agiletrack.hardware.sitl import (
    POSE_PORT_OFFSET,
    POSE_RENEW_S,
    POSE_SUBSCRIBE,
    POSE_UNSUBSCRIBE,
    unpack_pose,
)

__all__ = ["CLI", "READY_TIMEOUT_S", "PoseMonitor", "Sitl", "env", "free_port", "run_cli"]
READY_TIMEOUT_S = 60.0




class Sitl:
    """``agiletrack sitl`` in a subprocess; ``stop()`` returns its summary."""

    def __init__(self, tmp_path, *args: str, n: int = 1):
        self.port = free_port()
        self.summary_path = tmp_path / f"sitl-{self.port}.json"
        self.proc = subprocess.Popen(
            [*CLI, "sitl", "--port", str(self.port), "--n", str(n),
             "--summary", str(self.summary_path), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env())
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(READY_TIMEOUT_S):
            self.proc.kill()
            raise RuntimeError("sitl did not start: " + "".join(self.lines))

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.strip() == "ready":
                self._ready.set()

    @property
    def uri(self) -> str:
        return f"udp://127.0.0.1:{self.port}"

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=20)
        return json.loads(self.summary_path.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


class PoseMonitor:
    """Subscribes to a vehicle's pose stream and keeps (arrival time, pose)."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port + POSE_PORT_OFFSET))
        self.sock.settimeout(0.05)
        self.poses: list = []
        self._stop = False
        self.sock.send(POSE_SUBSCRIBE)
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        renewed = time.perf_counter()
        while not self._stop:
            if time.perf_counter() - renewed >= POSE_RENEW_S:  # a subscription lapses
                with contextlib.suppress(OSError):
                    self.sock.send(POSE_SUBSCRIBE)
                renewed = time.perf_counter()
            try:
                data = self.sock.recv(128)
            except (TimeoutError, OSError):
                continue
            p = unpack_pose(data)
            if p is not None:
                self.poses.append((time.perf_counter(), p))

    def wait_for(self, predicate, timeout_s: float):
        until = time.perf_counter() + timeout_s
        while time.perf_counter() < until:
            if self.poses and predicate(self.poses[-1][1]):
                return self.poses[-1]
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self._stop = True
        with contextlib.suppress(OSError):
            self.sock.send(POSE_UNSUBSCRIBE)
        self._th.join(timeout=1)
        self.sock.close()

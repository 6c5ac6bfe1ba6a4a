"""A real ``magbias serve`` process on a free loopback port."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

from tests.helpers.api import bearer


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LiveServer:
    """A ``magbias serve`` subprocess."""

    base_url: str
    admin_key: str
    process: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path

    def headers(self, key: str | None = None) -> dict[str, str]:
        return bearer(key or self.admin_key)


@contextlib.contextmanager
def live_server(database_url: str, workdir: Path, **env: str) -> Iterator[LiveServer]:
    port = free_port()
    out, err = workdir / "serve.out", workdir / "serve.err"
    environ = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": database_url,
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_HOST": "127.0.0.1",
        "MAGBIAS_DEMO": "false",
        **env,
    }
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--no-scheduler"],
            cwd=workdir,
            env=environ,
            stdout=fo,
            stderr=fe,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {err.read_text()[-3000:]}")
            try:
                if httpx.get(base + "/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server did not become ready: {err.read_text()[-3000:]}")
            time.sleep(0.1)
        key = (workdir / "magbias-admin.key").read_text().strip()
        yield LiveServer(base, key, proc, out, err)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

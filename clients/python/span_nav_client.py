"""A client of span-nav's deployment server (`cargo run --release -p serve -- --bundle DIR`).

Needs only `requests`. The server keeps each session's history, so a step sends only the current
frames (one JPEG or PNG per camera, named by the camera) and, for point goal and urban, the goal
in the robot frame. docs/deployment.md has the routes and their payloads.

    client = SpanNavClient("http://127.0.0.1:8700")
    with client.open_session("vln", "Walk past the sofa and stop at the door.") as session:
        plan = session.step({"front": open("frame.jpg", "rb").read()})
        print(plan["waypoints"], plan["stop"])
"""

from __future__ import annotations

import base64
import json
from typing import Any, Mapping, Optional, Sequence

import requests


class ServerError(Exception):
    """A refused or failed request: the HTTP status and the server's error code and message."""

    def __init__(self, status: int, code: str, message: str):
        super().__init__(f"HTTP {status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message


def _reply(response: requests.Response) -> Any:
    if response.status_code >= 400:
        try:
            error = response.json()["error"]
            raise ServerError(response.status_code, error["code"], error["message"])
        except (ValueError, KeyError, TypeError):
            raise ServerError(response.status_code, "error", response.text) from None
    return response.json() if response.content else None


class SpanNavClient:
    """The server at `url`; `token` is its bearer token (the server's `--token-file`)."""

    def __init__(self, url: str = "http://127.0.0.1:8700", token: Optional[str] = None, timeout: float = 30.0):
        self.url = url.rstrip("/")
        self.timeout = timeout
        self.http = requests.Session()
        if token is not None:
            self.http.headers["Authorization"] = f"Bearer {token}"

    def healthy(self) -> bool:
        try:
            return self.http.get(f"{self.url}/healthz", timeout=self.timeout).status_code == 200
        except requests.RequestException:
            return False

    def info(self) -> dict:
        """The model, its cameras (names and sizes), the waypoints and their units, the tasks."""
        return _reply(self.http.get(f"{self.url}/v1/info", timeout=self.timeout))

    def open_session(
        self,
        task: str,
        instruction: str,
        goal: Optional[Sequence[float]] = None,
        cameras: Optional[Sequence[str]] = None,
        seed: Optional[int] = None,
    ) -> "Session":
        """Opens a session. `task` is `pointgoal`, `urban` or `vln`; `goal` (metres, robot frame)
        is used by the steps that give none; `cameras` names the cameras the client sends."""
        body: dict = {"task": task, "instruction": instruction}
        for key, value in (("goal", goal), ("cameras", cameras), ("seed", seed)):
            if value is not None:
                body[key] = list(value) if key != "seed" else value
        reply = _reply(self.http.post(f"{self.url}/v1/sessions", json=body, timeout=self.timeout))
        return Session(self, reply["session"])


class Session:
    """One planning session; steps run in order, each with a larger `seq`."""

    def __init__(self, client: SpanNavClient, session_id: str):
        self.client = client
        self.id = session_id
        self.seq = 0

    def step(
        self,
        frames: Mapping[str, bytes],
        goal: Optional[Sequence[float]] = None,
        occupancy: bool = False,
    ) -> dict:
        """Plans from this step's frames: camera name → the JPEG or PNG file's bytes. Returns
        `{seq, waypoints: [[x, y, yaw], ...], stop, stop_probability, latency_ms}` (metres and
        radians in the robot frame, x forward, y left) and, with `occupancy`, the decoded grid
        (see `unpack_occupancy`)."""
        meta: dict = {"seq": self.seq}
        if goal is not None:
            meta["goal"] = [float(goal[0]), float(goal[1])]
        files = [("json", (None, json.dumps(meta), "application/json"))]
        files += [(name, (name, data, "application/octet-stream")) for name, data in frames.items()]
        url = f"{self.client.url}/v1/sessions/{self.id}/step"
        params = {"occupancy": "1"} if occupancy else None
        reply = _reply(self.client.http.post(url, files=files, params=params, timeout=self.client.timeout))
        self.seq += 1
        return reply

    def reset(self) -> None:
        """Starts a new episode with the same instruction (the history is cleared)."""
        _reply(self.client.http.post(f"{self.client.url}/v1/sessions/{self.id}/reset", timeout=self.client.timeout))
        self.seq = 0

    def close(self) -> None:
        _reply(self.client.http.delete(f"{self.client.url}/v1/sessions/{self.id}", timeout=self.client.timeout))

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.close()
        except (ServerError, requests.RequestException):
            pass


def unpack_occupancy(reply: dict) -> list:
    """A step reply's occupancy as nested lists `[Z][X][Y]` of 0/1: voxel `i` (y fastest) is bit
    `i % 8`, least significant first, of byte `i // 8` (the dataset format's layout)."""
    grid = reply["occupancy"]
    z, x, y = grid["shape"]
    bits = base64.b64decode(grid["bits"])
    cell = lambda i: (bits[i // 8] >> (i % 8)) & 1  # noqa: E731
    return [[[cell((k * x + i) * y + j) for j in range(y)] for i in range(x)] for k in range(z)]

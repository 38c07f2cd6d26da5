"""A fake engine for the API: every target method, the optional ones included."""

from __future__ import annotations

from datetime import date
from typing import Any

from scheduler.engine.control import CameraBusyError
from scheduler.engine.feed import LogFeed
from scheduler.errors import NotFoundError
from scheduler.protocol import Command


class FullEngine:
    """Records what reaches it; ``ghost`` is no camera, ``busy`` is under safety."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.state: dict[str, Any] = {"cameras": [], "buses": [], "n": 0}
        self.feed = LogFeed(start=100, keep=5)

    def status(self) -> dict[str, Any]:
        return dict(self.state)

    def _camera(self, camera: str) -> None:
        if camera == "ghost":
            raise NotFoundError("no camera 'ghost'; did you mean 'gate'?")
        if camera == "busy":
            raise CameraBusyError("camera busy is under safety control")

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        self._camera(camera)
        self.calls.append(("manual", camera, command, duration_s, actor))
        return {"camera": camera, "message": "sent"}

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        self._camera(camera)
        self.calls.append(("hold", camera, duration_s, actor))
        return {"camera": camera, "message": "held"}

    def release(self, camera: str, actor: str) -> dict[str, Any]:
        self._camera(camera)
        self.calls.append(("release", camera, actor))
        return {"camera": camera, "message": "released"}

    def reload(self) -> dict[str, Any]:
        self.calls.append(("reload",))
        return {"changed": [], "message": "reloaded: 0 changed"}

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        self.calls.append(("pause", cameras, duration_s, actor))
        return {"cameras": cameras or [], "until": None, "message": "paused"}

    def unpause(self, cameras: list[str] | None, actor: str) -> dict[str, Any]:
        self.calls.append(("unpause", cameras, actor))
        return {"cameras": cameras or [], "message": "resumed"}

    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]:
        if name != "gate-open":
            raise NotFoundError(f"no alarm listens for event {name!r}")
        self.calls.append(("event", name, active, actor))
        return {"event": name, "active": active, "message": f"{name} {'on' if active else 'off'}"}

    def set_enabled(self, name: str, enabled: bool, actor: str) -> dict[str, Any]:
        if name != "walk":
            raise NotFoundError(f"no tour, job or alarm named {name!r}")
        self.calls.append(("set_enabled", name, enabled, actor))
        word = "enabled" if enabled else "disabled"
        return {"name": name, "enabled": enabled, "message": f"{word} tour {name}"}

    def metrics(self) -> tuple[bytes, str]:
        return b"# metrics\n", "text/plain; version=0.0.4; charset=utf-8"

    def timeline_svg(self, day: date | None) -> str:
        self.calls.append(("timeline", day))
        return f'<svg xmlns="http://www.w3.org/2000/svg"><title>{day}</title></svg>'

    def log_since(self, seq: int | None) -> tuple[list[dict[str, Any]], int]:
        return self.feed.since(seq)

    def log_entries(self, limit: int, camera: str | None, kind: str | None) -> list[dict[str, Any]]:
        self.calls.append(("log", limit, camera, kind))
        return [{"kind": kind or "audit", "camera": camera, "n": i} for i in range(min(limit, 3))]

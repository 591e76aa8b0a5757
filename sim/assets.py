"""Where the gym-aloha MJCF assets live. They are loaded from the installed package, never copied."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from ghost_logs.errors import SimError


@cache
def aloha_assets_dir() -> Path:
    try:
        import gym_aloha
    except ImportError as exc:  # pragma: no cover - a dependency of the distribution
        raise SimError("the simulator needs the 'gym-aloha' package (pip install gym-aloha==0.1.5)") from exc
    path = Path(gym_aloha.__file__).resolve().parent / "assets"
    for name in ("scene.xml", "vx300s_dependencies.xml", "vx300s_left.xml", "vx300s_right.xml"):
        if not (path / name).is_file():
            raise SimError(f"gym-aloha assets incomplete: {path / name} is missing; reinstall gym-aloha==0.1.5")
    return path

"""Run the checks on episodes: :func:`doctor_episode` for one file, :func:`doctor` for many."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from ghost_logs import storage
from ghost_logs.doctor import calibration, robot, stats, subgoals, timing, tracking
from ghost_logs.doctor.config import CHECK_GROUPS, IMAGE_GROUPS, DoctorConfig
from ghost_logs.doctor.episode import load_episode
from ghost_logs.doctor.findings import Finding, severity_rank
from ghost_logs.errors import GhostError, LogFormatError
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.workspace import find_episode_urls

_CHECKS = {"time": timing.check, "calibration": calibration.check, "tracking": tracking.check,
           "robot": robot.check, "subgoals": subgoals.check, "stats": stats.check}
DEFAULT_GROUPS = tuple(g for g in CHECK_GROUPS if g not in IMAGE_GROUPS)


@dataclass
class DoctorReport:
    """Findings of every episode checked, and how many frames the image checks decoded."""

    findings: list[Finding] = field(default_factory=list)
    episodes: int = 0
    frames_decoded: int = 0

    def worst(self) -> str | None:
        return max((f.severity for f in self.findings), key=severity_rank, default=None)

    def fails(self, fail_on: str) -> bool:
        """Whether a finding at or above ``fail_on`` (``warn`` | ``error``) was raised."""
        return any(severity_rank(f.severity) >= severity_rank(fail_on) for f in self.findings)


def check_groups(groups: Iterable[str] | None) -> tuple[str, ...]:
    """The groups to run, validated; None is every group but the image ones."""
    if groups is None:
        return DEFAULT_GROUPS
    out = tuple(dict.fromkeys(groups))
    unknown = [g for g in out if g not in CHECK_GROUPS]
    if unknown:
        raise GhostError(f"unknown check group(s) {', '.join(unknown)}; choose from {', '.join(CHECK_GROUPS)}")
    return out


def doctor_episode(path: str | os.PathLike[str], config: DoctorConfig | None = None,
                   groups: Iterable[str] | None = None) -> DoctorReport:
    """Check one episode. A file that cannot be read at all is one LOG001 error finding."""
    cfg = config or DoctorConfig()
    chosen = check_groups(groups)
    report = DoctorReport(episodes=1)
    try:
        with EpisodeReader(path) as reader:
            report.findings, report.frames_decoded = check_reader(reader, cfg, chosen)
    except LogFormatError as exc:
        report.findings.append(Finding(
            rule="LOG001", severity="error", episode_id="", path=str(path), message=str(exc),
            fix="run `ghost logs check` on it, then `ghost logs recover` or re-record"))
    return report


def check_reader(reader: EpisodeReader, config: DoctorConfig | None = None,
                 groups: Iterable[str] | None = None) -> tuple[list[Finding], int]:
    """Findings of an open episode, and the number of frames the image checks decoded."""
    cfg = config or DoctorConfig()
    chosen = check_groups(groups)
    data = load_episode(reader)
    findings: list[Finding] = []
    for g in chosen:
        if g in _CHECKS:
            findings += _CHECKS[g](data, cfg)
    frames_decoded = 0
    if "frames" in chosen:
        from ghost_logs.doctor import frames

        found, frames_decoded = frames.check(reader, data, cfg)
        findings += found
    return findings, frames_decoded


def doctor(paths: Sequence[str | os.PathLike[str]], config: DoctorConfig | None = None,
           groups: Iterable[str] | None = None) -> DoctorReport:
    """Check every episode in ``paths`` (files, or folders searched for ``.mcap``)."""
    chosen = check_groups(groups)
    total = DoctorReport()
    for path in episode_files(paths):
        r = doctor_episode(path, config, chosen)
        total.findings += r.findings
        total.episodes += 1
        total.frames_decoded += r.frames_decoded
    return total


def episode_files(paths: Sequence[str | os.PathLike[str]]) -> list[storage.Location]:
    """The episodes of ``paths``: files, folders searched for ``.mcap``, and URLs (an object, or a
    prefix listed once)."""
    out: list[storage.Location] = []
    for p in map(storage.location, paths):
        if isinstance(p, str):
            out += _remote_files(p)
        elif p.is_dir():
            found = sorted(q for q in p.rglob("*.mcap") if q.is_file())
            if not found:
                raise GhostError(f"{p}: folder holds no .mcap episode files")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise GhostError(f"{p}: no such episode file or folder")
    return out


def _remote_files(url: str) -> list[str]:
    found = find_episode_urls(url)
    if not found:
        raise GhostError(f"{url}: no .mcap episode object there or under it")
    return found

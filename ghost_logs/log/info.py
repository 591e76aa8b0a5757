"""``ghost logs info``: a summary of one episode file, as a dict and as text."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ghost_logs.log.reader import EpisodeReader


def episode_info(path: str | Path) -> dict[str, object]:
    """Topics with types and counts, duration, cameras with calibration, and the episode record."""
    with EpisodeReader(path) as r:
        rec = r.record
        return {
            "path": str(r.path),
            "size_bytes": r.file_size,
            "num_steps": r.num_steps,
            "duration_s": rec.duration_s,
            "topics": [{"topic": t.topic, "type": t.type, "count": t.count} for t in r.topics.values()],
            "cameras": {
                name: {
                    "width": c.width, "height": c.height, "K": c.K.tolist(), "D": c.D.tolist(),
                    "parent_frame": c.parent_frame, "T_parent_optical": np.round(c.T_parent_optical, 6).tolist(),
                    "has_depth": c.has_depth,
                }
                for name, c in r.cameras.items()
            },
            "episode": rec.as_dict(),
        }


def format_info(info: dict[str, object]) -> str:
    ep = info["episode"]
    lines = [
        f"{info['path']}  ({info['size_bytes'] / 1e6:.2f} MB)",
        f"  episode   {ep['episode_id']}  status={ep['status']}",
        f"  kind      {ep['kind']}  embodiment={ep['embodiment']}  source={ep['source']}",
        f"  task      {ep['task']}  \"{ep['instruction']}\"",
        f"  steps     {info['num_steps']} at {ep['fps']:g} Hz  ({info['duration_s']:.2f} s)",
        f"  outcome   success={ep['success']} steps_completed={ep['steps_completed']}/{ep['steps_total']} score={ep['score']}",
    ]
    if ep.get("policy"):
        lines.append(f"  policy    {ep['policy']}  checkpoint={ep['checkpoint']}")
    lines.append("  cameras")
    for name, c in info["cameras"].items():
        K = c["K"]
        t = [row[3] for row in c["T_parent_optical"][:3]]
        lines.append(
            f"    {name:<8} {c['width']}x{c['height']} fx={K[0][0]:.1f} fy={K[1][1]:.1f} cx={K[0][2]:.1f} cy={K[1][2]:.1f}"
            f"  at ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) m in {c['parent_frame']}  depth={'yes' if c['has_depth'] else 'no'}"
        )
    lines.append("  topics")
    width = max((len(t["topic"]) for t in info["topics"]), default=10)
    for t in info["topics"]:
        lines.append(f"    {t['topic']:<{width}}  {t['count']:>6}  {t['type']}")
    return "\n".join(lines)

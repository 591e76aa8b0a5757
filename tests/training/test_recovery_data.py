"""Recovery data end to end: an episode with a second action stream (``/action/expert``) and
intervention flags, written through ``EpisodeWriter``; the catalog's recovery columns select it
in a split, and π_lo's dataset learns the expert's label, read back here with the mcap library's
own ROS 2 decoder."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ghost_logs.cli.main import main
from ghost_logs.errors import WriterError
from ghost_logs.log.copy import copy_episode
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.log.writer import EpisodeWriter
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.workspace import Workspace
from training.data import LoDataConfig, LoDataset, split_episodes
from training.preprocess import PreprocessConfig

N = 20


def _mcap_actions(path: Path, topic: str) -> dict[int, np.ndarray]:
    """log time -> (10,) action of ``topic``, decoded by mcap_ros2 (not the platform's reader)."""
    out = {}
    with open(path, "rb") as f:
        for _, ch, msg, ros in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic]):
            assert ch.topic == topic
            out[msg.log_time] = np.concatenate([ros.position_m, ros.rotation_6d, [ros.gripper_opening_m]])
    return out


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two plain demos and one DART-style copy with expert labels and two intervention steps."""
    root = tmp_path_factory.mktemp("recovery_ws")
    ep = Workspace(root).episodes_dir
    ep.mkdir(parents=True)
    for i in range(2):
        write_synthetic_episode(ep / f"plain_{i}.mcap", num_steps=N, seed=i, cameras=default_cameras(64, 48))
    src = write_synthetic_episode(root / "src.mcap", num_steps=N, seed=5, cameras=default_cameras(64, 48))
    rng = np.random.default_rng(0)
    with EpisodeReader(src) as r:
        labels = r.trajectory()["action"] + rng.normal(0, 0.01, (N, 10))
        flags = np.zeros(N, bool)
        flags[[3, 4]] = True
        info = dataclasses.replace(r.record.info, episode_id="00000000-0000-4000-8000-00000000da27",
                                   extra={"dart_noise_m": "0.01", "recovery": "miss", "miss_prob": "0.2"})
        copy_episode(r, ep / "dart.mcap", info, expert_action=labels, intervention=flags)
    assert main(["index", "-w", str(root)]) == 0
    # The labels are under test, not the instruction encoder: a stored embedding spares loading it.
    cache = Workspace(root).cache_dir / "instructions-minilm.json"
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({"put the red mug in the bin": [0.0] * 384}))
    return root


def test_split_selects_recovery_data_by_its_columns(ws: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = str(ws)
    for name, where in (("dart", "dart_noise_m > 0"), ("miss", "recovery = 'miss'"), ("labelled", "has_expert_action"),
                        ("takeover", "has_intervention AND num_intervention_steps = 2"), ("plain", "NOT has_expert_action")):
        assert main(["split", "create", name, "-w", w, "--where", where, "--val-frac", "0"]) == 0
    capsys.readouterr()
    for name in ("dart", "miss", "labelled", "takeover"):
        _, eps = split_episodes(ws, name)
        assert [e.path.name for e in eps] == ["dart.mcap"]
    _, plain = split_episodes(ws, "plain")
    assert sorted(e.path.name for e in plain) == ["plain_0.mcap", "plain_1.mcap"]


def test_lo_dataset_learns_the_expert_label(ws: Path) -> None:
    main(["split", "create", "every", "-w", str(ws), "--where", "true", "--val-frac", "0"])
    _, eps = split_episodes(ws, "every")
    pre = PreprocessConfig(cameras=("left",), image_hw=(48, 64), patch_px=0, depth_cameras=())
    ds = LoDataset(eps, pre, ws, LoDataConfig(images=()), progress=False)
    for e, ep in enumerate(ds.episodes):
        expert, executed = _mcap_actions(ep.path, "/action/expert"), _mcap_actions(ep.path, "/action")
        with EpisodeReader(ep.path) as r:
            times = r.step_times_ns
        want = expert if ep.path.name == "dart.mcap" else executed
        assert (len(expert) == N) == (ep.path.name == "dart.mcap")
        i = int(np.flatnonzero((ds.samples[:, 0] == e) & (ds.samples[:, 1] == 2))[0])
        item = ds[i]
        np.testing.assert_allclose(item["action"], np.stack([want[int(times[t])] for t in range(2, 18)]), atol=1e-6)
        if ep.path.name == "dart.mcap":  # the observation is still what was executed
            assert not np.allclose(item["action"], np.stack([executed[int(times[t])] for t in range(2, 18)]), atol=1e-3)


def test_intervention_flags_are_written_per_step_and_validated(tmp_path: Path) -> None:
    from ghost_logs.log.records import EpisodeInfo

    kp = np.array([[0.0, 0, 0.1], [0, 0.02, 0.1], [0, -0.02, 0.1], [0, 0, 0.08]])
    with EpisodeWriter(tmp_path / "t.mcap", EpisodeInfo(kind="rollout", embodiment="aloha-right", task="t"), cameras=[]) as w:
        for k in range(4):
            w.write_step(keypoints=kp + 0.01 * k, gripper_opening_m=0.05, intervention=k >= 2)
        with pytest.raises(WriterError, match="intervention"):
            w.write_step(keypoints=kp, gripper_opening_m=0.05, intervention="yes")  # type: ignore[arg-type]
    with open(tmp_path / "t.mcap", "rb") as f:
        flags = [ros.data for *_, ros in make_reader(f, decoder_factories=[DecoderFactory()])
                 .iter_decoded_messages(topics=["/intervention"])]
    assert flags == [False, False, True, True]

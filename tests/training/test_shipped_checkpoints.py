"""The run folders shipped in training/checkpoints/: their bytes match SHA256SUMS (hashlib, not the
project's hashing) and each loads as the policy its README says, with every weight finite."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import torch

from training.runs import load_policy

SHIPPED = Path(__file__).parents[2] / "training" / "checkpoints"
FOLDERS = sorted(p for p in SHIPPED.iterdir() if p.is_dir())


def test_there_is_a_shipped_high_and_low_level():
    assert {p.name.split("-")[0] for p in FOLDERS} >= {"hi", "lo"}


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_shipped_run_matches_its_sums_and_loads(folder: Path):
    lines = (folder / "SHA256SUMS").read_text().splitlines()
    listed = {name: digest for digest, name in (line.split("  ", 1) for line in lines)}
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert on_disk - {"SHA256SUMS", "README.md"} == set(listed)
    for name, digest in listed.items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    pol = load_policy(folder)
    assert pol.method == folder.name.split("-")[0]
    assert all(torch.isfinite(p).all() for p in pol.model.parameters())

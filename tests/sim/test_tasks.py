from __future__ import annotations

import numpy as np
import pytest

from ghost_logs.errors import SimError
from sim.objects import MUGS, PLATES, PROPS
from sim.tasks import get_task, task_names
from sim.tasks.pick_and_place import REGION

PAPER_TASKS = ["mug-in-bin", "mug-on-table", "plate-in-bin", "plate-on-table"]


def test_registry_lists_the_paper_tasks() -> None:
    assert task_names() == PAPER_TASKS
    assert [s.label for s in get_task("mug-in-bin").steps] == ["grasp", "place"]
    assert get_task("mug-on-table").robot_data is False


def test_unknown_task_lists_the_valid_ones() -> None:
    with pytest.raises(SimError) as e:
        get_task("mug-in-sink")
    for name in PAPER_TASKS:
        assert name in str(e.value)


def test_props_differ_in_colour_and_mugs_in_shape() -> None:
    assert len({p.colour for p in MUGS.values()}) == 3 and len({p.shape for p in MUGS.values()}) == 3
    assert len({p.colour for p in PLATES.values()}) == 3 and len({p.rgba for p in PLATES.values()}) == 3


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_layouts_are_seeded_random_and_do_not_overlap(name: str) -> None:
    task = get_task(name)
    a = task.sample_layout(np.random.default_rng(7))
    assert a == task.sample_layout(np.random.default_rng(7))
    targets = {task.sample_layout(np.random.default_rng(s)).target for s in range(30)}
    assert targets == set(task.variants)  # every object gets demonstrations
    for s in range(30):
        lay = task.sample_layout(np.random.default_rng(s))
        assert set(lay.props) == set(task.variants)
        rx, ry = REGION[task.kind]
        pts = list(lay.props.items())
        for i, (n1, (x1, y1, _)) in enumerate(pts):
            assert rx[0] <= x1 <= rx[1] and ry[0] <= y1 <= ry[1]
            for n2, (x2, y2, _) in pts[i + 1:]:
                assert np.hypot(x1 - x2, y1 - y2) > PROPS[n1].radius_m + PROPS[n2].radius_m
    assert len({task.sample_layout(np.random.default_rng(s)).props[a.target][:2] for s in range(5)}) == 5


def test_instruction_names_colour_object_and_target() -> None:
    assert get_task("mug-in-bin").instruction("red_mug") == "put the red mug in the bin"
    assert get_task("plate-on-table").instruction("pink_plate") == "put the pink plate on the table"
    with pytest.raises(SimError, match="valid: red_mug"):
        get_task("mug-in-bin").sample_layout(np.random.default_rng(0), "pink_plate")


def test_a_new_family_is_just_a_new_module(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    import sim.tasks as pkg
    from sim.tasks import base

    (tmp_path / "wiggle.py").write_text(
        "from sim.tasks.base import Task, TaskStep, register\n"
        "class Wiggle(Task):\n"
        "    name = 'wiggle'\n"
        "    family = 'wiggle'\n"
        "    steps = (TaskStep('wiggle', 'wiggles'),)\n"
        "register(Wiggle())\n"
    )
    monkeypatch.setattr(pkg, "__path__", [*pkg.__path__, str(tmp_path)])
    monkeypatch.setattr(base, "_LOADED", False)
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    try:
        assert "wiggle" in task_names() and get_task("wiggle").family == "wiggle"
    finally:
        import sys

        sys.modules.pop("sim.tasks.wiggle", None)
    with pytest.raises(SimError, match="registered twice"):
        base.register(get_task("mug-in-bin"))

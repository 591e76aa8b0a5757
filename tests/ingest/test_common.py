from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ghost_logs.errors import IngestError
from ghost_logs.ingest.common import (
    OutputBatch,
    camera_spec_from_dict,
    depth_m_to_mm,
    nearest_previous,
    parse_transform,
    step_times,
)


def test_step_clock_keeps_an_end_that_is_a_rounded_frame_time():
    end = round(19 * 1e9 / 30)  # the 20th frame of a 30 Hz video
    assert len(step_times(0, end, 30.0)) == 20
    assert len(step_times(0, end, 15.0)) == 10
    assert len(step_times(0, end - 1, 30.0)) == 19
    assert len(step_times(5, 4, 15.0)) == 0


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**12), st.integers(0, 10**10), st.floats(0.5, 1000.0))
def test_step_clock_is_regular_and_bounded(start, span, fps):
    t = step_times(start, start + span, fps)
    assert t[0] == start and t[-1] <= start + span
    assert start + round(len(t) * 1e9 / fps) > start + span  # no step left out
    np.testing.assert_array_equal(t, start + np.round(np.arange(len(t)) * 1e9 / fps).astype(np.int64))


def test_nearest_previous_handles_unsorted_sources_and_ties():
    src = np.array([30, 10, 20, 20])
    np.testing.assert_array_equal(nearest_previous(src, np.array([5, 10, 19, 20, 25, 99])), [-1, 1, 1, 3, 3, 0])


def test_depth_metres_to_millimetres():
    d = np.array([[0.5, np.nan, -1.0], [np.inf, 70.0, 0.0015]], dtype=np.float32)
    np.testing.assert_array_equal(depth_m_to_mm(d), [[500, 0, 0], [0, 65535, 2]])


def test_transform_parsing():
    T = parse_transform({"translation": [1, 2, 3], "quaternion_xyzw": [0, 0, 1, 0]}, "T")
    np.testing.assert_allclose(T, [[-1, 0, 0, 1], [0, -1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-12)
    with pytest.raises(IngestError, match="not orthonormal"):
        parse_transform([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "T")
    with pytest.raises(IngestError, match=r"shape \(4, 4\)"):
        parse_transform([1, 2, 3], "T")


def test_camera_spec_takes_flat_K_and_names_what_is_missing():
    spec = camera_spec_from_dict("c", {"K": list(range(1, 10)), "width": 4, "height": 3,
                                       "T_world_optical": np.eye(4).tolist()}, "here")
    assert spec.K[1, 2] == 6
    with pytest.raises(IngestError, match=r"here: camera 'c' has no calibration \(K, width missing\)"):
        camera_spec_from_dict("c", {"height": 3, "T_world_optical": np.eye(4).tolist()}, "here")


def test_output_batch_is_all_or_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with OutputBatch(tmp_path) as b:
            b.reserve("a").write_bytes(b"x")
            b.reserve("b").write_bytes(b"y")
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
    with OutputBatch(tmp_path) as b:
        tmp = b.reserve("a/b")
        assert not tmp.name.endswith(".mcap")  # invisible to a folder scan for episodes
        tmp.write_bytes(b"x")
    assert [p.name for p in tmp_path.iterdir()] == ["a_b.mcap"]

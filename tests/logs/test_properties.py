"""Property tests: any finite values the writer accepts come back bit-identical."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ghost_logs import EpisodeReader, EpisodeWriter
from ghost_logs.geometry import matrix_from_rotation_6d, rotation_6d_from_matrix
from ghost_logs.log.records import EpisodeInfo

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=25, deadline=None)
@given(
    kp=arrays(np.float64, (3, 4, 3), elements=finite),
    action=arrays(np.float64, (3, 10), elements=finite),
    opening=st.lists(finite, min_size=3, max_size=3),
    gaps=st.lists(st.integers(1, 10**12), min_size=3, max_size=3),
)
def test_floats_and_times_round_trip_exactly(tmp_path_factory, kp, action, opening, gaps):
    path = tmp_path_factory.mktemp("prop") / "e.mcap"
    info = EpisodeInfo(kind="teleop", embodiment="aloha-right", task="t")
    times = np.cumsum(gaps) + 10**9
    with EpisodeWriter(path, info, start_time_ns=10**9) as w:
        for k in range(3):
            w.write_step(keypoints=kp[k], gripper_opening_m=opening[k], action=action[k], log_time_ns=int(times[k]))
    with EpisodeReader(path) as r:
        assert r.step_times_ns.tolist() == times.tolist()
        for k, s in enumerate(r.iter_steps()):
            np.testing.assert_array_equal(s.keypoints, kp[k])
            np.testing.assert_array_equal(s.action, action[k])
            assert s.gripper_opening_m == opening[k]


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, (3, 3), elements=st.floats(-1, 1)))
def test_rotation_6d_inverse_on_any_rotation(a):
    q, r = np.linalg.qr(a + np.eye(3) * 3)  # well-conditioned
    R = q * np.sign(np.linalg.det(q))
    np.testing.assert_allclose(matrix_from_rotation_6d(rotation_6d_from_matrix(R)), R, atol=1e-9)

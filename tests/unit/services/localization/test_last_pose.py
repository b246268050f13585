"""The last-pose file a restarted localisation starts from."""

from __future__ import annotations

import math
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.localization.last_pose import StoredPose, load_pose, save_pose

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(min_value=-math.pi, max_value=math.pi), finite)
def test_round_trip(tmp_path_factory: object, x: float, y: float, yaw: float, stamp: float) -> None:
    path = Path(tmp_path_factory.mktemp("pose")) / "pose.json"  # type: ignore[attr-defined]
    save_pose(path, StoredPose(x, y, yaw, stamp))
    assert load_pose(path) == StoredPose(x, y, yaw, stamp)


def test_missing_torn_or_non_finite_files_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "pose.json"
    assert load_pose(path) is None
    path.write_text('{"x": 1.0, "y": 2.0, "ya')  # a torn write
    assert load_pose(path) is None
    path.write_text('{"x": NaN, "y": 2.0, "yaw": 0.0, "stamp": 1.0}')
    assert load_pose(path) is None
    path.write_text('{"x": 1.0, "y": 2.0, "yaw": 0.0}')
    assert load_pose(path) is None


def test_save_replaces_atomically(tmp_path: Path) -> None:
    path = tmp_path / "pose.json"
    save_pose(path, StoredPose(1.0, 2.0, 0.5, 10.0))
    save_pose(path, StoredPose(3.0, 4.0, -0.5, 11.0))
    assert load_pose(path) == StoredPose(3.0, 4.0, -0.5, 11.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose.json"]

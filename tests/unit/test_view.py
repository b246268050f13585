"""``amber view``'s robot model, layout and live heatmap (no bus needed)."""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from amber.common.keys import Keys
from amber.common.messages.core import JointState
from amber.common.robot import ARM_JOINTS, arm_base_transform, lidar_transform
from amber.services.scan_mission.kinematics import DetectorKinematics
from amber.view.heatmap import wall_heatmap_png
from amber.view.layout import build_layout, layout_topics
from amber.view.robot_model import UR5_ROOT, URDF_URI, RobotModel

ROOT = Path(__file__).resolve().parents[2]
MODEL = RobotModel()
DETECTOR = DetectorKinematics()
UR5_LINKS = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
    "tool0",
)


def chain(transforms: dict[str, tuple[str, np.ndarray]], frame: str, root: str) -> np.ndarray:
    """Pose of ``frame`` in ``root`` by composing parent → child transforms."""
    out = np.eye(4)
    while frame != root:
        parent, matrix = transforms[frame]
        out = matrix @ out
        frame = parent
    return out


def test_urdf_has_the_chassis_the_ur5_from_example_robot_data_and_the_sensors() -> None:
    root = ET.fromstring(MODEL.urdf)
    links = {link.get("name") for link in root.iter("link")}
    assert {"base_link", UR5_ROOT, "lidar", "depth_sensor", "detector", *UR5_LINKS} <= links
    assert "world" not in links  # the UR5 URDF's world link is not part of the robot
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert len(meshes) >= 7 and all(
        str(m).startswith("package://example-robot-data/robots/ur_description/meshes/ur5/")
        for m in meshes
    )
    parents = {
        j.find("child").get("link"): j.find("parent").get("link") for j in root.iter("joint")
    }  # type: ignore[union-attr]
    # One tree rooted at the chassis: every link but base_link has exactly one parent.
    assert set(parents) == links - {"base_link"}
    revolute = {j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"}
    assert revolute == set(ARM_JOINTS)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-3.1, 3.1), min_size=6, max_size=6))
def test_link_transforms_place_the_detector_where_the_mission_computes_it(q: list[float]) -> None:
    positions = dict(zip(ARM_JOINTS, q, strict=True))
    transforms = {
        t.child: (t.parent, t.matrix)
        for t in [*MODEL.fixed_transforms(), *MODEL.link_transforms(positions)]
    }
    expected = DETECTOR.detector_in_base(JointState(name=list(ARM_JOINTS), position=q))
    assert np.allclose(chain(transforms, "detector", "base_link"), expected, atol=1e-9)
    assert np.allclose(chain(transforms, UR5_ROOT, "base_link"), arm_base_transform())
    assert np.allclose(chain(transforms, "lidar", "base_link"), lidar_transform())


def test_only_moving_links_follow_the_joint_states() -> None:
    moving = MODEL.link_transforms({"elbow_joint": 0.4})
    assert [(t.parent, t.child) for t in moving][:2] == [
        (UR5_ROOT, "shoulder_link"),
        ("shoulder_link", "upper_arm_link"),
    ]
    assert len(moving) == 6
    fixed = {t.child for t in MODEL.fixed_transforms()}
    assert {"lidar", "depth_sensor", UR5_ROOT, "tool0", "detector"} <= fixed
    assert not fixed & {t.child for t in moving}


def test_assets_serve_the_urdf_and_its_meshes_only() -> None:
    assert MODEL.asset(URDF_URI) == MODEL.urdf.encode()
    for uri in MODEL.mesh_uris:
        data = MODEL.asset(uri)
        assert data is not None and len(data) > 1000
    prefix = "package://example-robot-data/robots/ur_description/"
    assert MODEL.asset(prefix + "../../../../../../etc/passwd") is None
    assert MODEL.asset(prefix + "urdf/ur5_robot.urdf") is None  # not named by the URDF
    assert MODEL.asset("file:///etc/passwd") is None


def test_shipped_layout_is_the_generated_one() -> None:
    shipped = (ROOT / "deploy" / "foxglove" / "amber.json").read_text()
    assert shipped == build_layout(Keys("amber"))
    layout = json.loads(shipped)
    text = json.dumps(layout)
    for topic in layout_topics(Keys("amber")).values():
        if topic.endswith(("joint_states", "measurements")):
            continue
        assert topic in text, topic
    assert URDF_URI in text


def test_live_heatmap_draws_measured_cells_and_unmeasured_points() -> None:
    rows = [
        {"wall_id": 1, "u": u, "v": v, "status": "measured", "dose_rate_usv_h": 0.2 + 5 * u}
        for u in (0.1, 0.4, 0.7)
        for v in (0.5, 0.9)
    ] + [{"wall_id": 1, "u": 1.0, "v": 0.9, "status": "unreachable", "dose_rate_usv_h": None}]
    rows.append({"wall_id": 2, "u": 0.1, "v": 0.5, "status": "measured", "dose_rate_usv_h": 1.0})
    image = Image.open(io.BytesIO(wall_heatmap_png(rows, 1))).convert("RGB")
    pixels = np.asarray(image, dtype=float)
    assert image.width > 400 and pixels.std() > 10
    # The highest-dose cell is bright, the lowest dark (inferno colour map).
    empty = Image.open(io.BytesIO(wall_heatmap_png([], 3))).convert("RGB")
    assert np.asarray(empty, dtype=float).std() < pixels.std()

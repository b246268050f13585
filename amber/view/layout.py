"""The shipped Foxglove layout, ``deploy/foxglove/amber.json``, built with foxglove-sdk.

Made with :mod:`foxglove.layouts` (the SDK's typed layout model) rather than written by
hand, so every topic it names is one ``amber view`` serves (the unit test checks the
shipped file equals :func:`build_layout` and names only served topics). Regenerate with
``amber view --write-layout deploy/foxglove/amber.json``.

Panels: the 3D view (robot from the URDF, map, scan, pose, AMCL particles, path,
measurement markers), a top-down map, the current wall's heatmap and the mission state
(an indicator coloured by state, the latest progress and the latest measurement).
"""

from __future__ import annotations

from typing import Any

from amber.common.keys import Keys
from amber.record import derived_channel
from amber.view.robot_model import URDF_URI


def layout_topics(keys: Keys) -> dict[str, str]:
    """The topics the layout shows, by role."""
    return {
        "map": derived_channel(keys, "map"),
        "scan": f"/{keys.sim_scan}",
        "pose": f"/{keys.localization_pose}",
        "particles": f"/{keys.localization_particles}",
        "path": f"/{keys.base_planner_path}",
        "markers": derived_channel(keys, "markers"),
        "joint_states": f"/{keys.sim_joint_states}",
        "heatmap": derived_channel(keys, "heatmap"),
        "state": f"/{keys.scan_mission_state}",
        "measurements": f"/{keys.scan_mission_measurements}",
    }


def _scene_topics(fl: Any, topics: dict[str, str], *, top_down: bool) -> dict[str, Any]:
    settings: dict[str, Any] = {
        topics["map"]: fl.BaseRendererGridTopicSettings(visible=True),
        topics["scan"]: fl.BaseRendererLaserScanTopicSettings(
            visible=True, color_mode="flat", flat_color="#ff3030", point_size=4.0
        ),
        topics["pose"]: fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color="#20c040", arrow_scale=(0.6, 0.12, 0.12)
        ),
        topics["particles"]: fl.BaseRendererPosesTopicSettings(
            visible=True, type="arrow", arrow_scale=(0.15, 0.03, 0.03)
        ),
        topics["path"]: fl.BaseRendererPosesTopicSettings(
            visible=True, type="line", line_width=0.04
        ),
        topics["markers"]: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
    }
    if top_down:
        settings[topics["particles"]] = fl.BaseRendererPosesTopicSettings(visible=False)
    return settings


def build_layout(keys: Keys | None = None) -> str:
    """The layout JSON for a robot prefix (default ``amber``)."""
    import foxglove.layouts as fl

    keys = keys or Keys()
    topics = layout_topics(keys)
    robot_layer = fl.BaseRendererUrdfLayerSettings(
        visible=True,
        source_type="url",
        url=URDF_URI,
        control_mode="transforms",
        display_mode="visual",
    )
    three_d = fl.ThreeDeePanel(
        title="3D: robot, map, scan, particles, measurements",
        config=fl.ThreeDeeConfig(
            follow_tf="base_link",
            fixed_frame="map",
            camera_state=fl.ThreeDeeCameraState(
                distance=7.0, perspective=True, phi=55.0, theta_offset=45.0
            ),
            layers={
                "amber-robot": robot_layer,
                "grid": fl.BaseRendererGridLayerSettings(visible=True),
            },
            topics=_scene_topics(fl, topics, top_down=False),
            scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(visible=False)),
        ),
    )
    top_view = fl.ThreeDeePanel(
        title="Map (top view)",
        config=fl.ThreeDeeConfig(
            fixed_frame="map",
            follow_tf="map",
            camera_state=fl.ThreeDeeCameraState(distance=14.0, perspective=False, phi=0.0),
            layers={"amber-robot": robot_layer},
            topics=_scene_topics(fl, topics, top_down=True),
            scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(visible=False)),
        ),
    )
    heatmap = fl.ImagePanel(
        title="Wall heatmap (current wall)",
        config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=topics["heatmap"])),
    )
    state = fl.RawMessagesPanel(
        title="Mission state",
        config=fl.RawMessagesConfig(topic_path=topics["state"], default_expanded=True),
    )
    colours = {
        "planning": "#2f6fd0",
        "running": "#17a035",
        "paused": "#e0a020",
        "canceled": "#808080",
        "completed": "#17702e",
        "failed": "#c02020",
    }
    indicator = fl.IndicatorPanel(
        title="Mission",
        config=fl.IndicatorConfig(
            path=f"{topics['state']}.state",
            style="background",
            rules=[
                fl.IndicatorRule(raw_value=name, operator="=", color=colour, label=name)
                for name, colour in colours.items()
            ],
            fallback_label="no mission",
            fallback_color="#404040",
        ),
    )
    measurements = fl.RawMessagesPanel(
        title="Latest measurement",
        config=fl.RawMessagesConfig(topic_path=topics["measurements"]),
    )
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=three_d),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[
                            fl.SplitItem(proportion=3, content=top_view),
                            fl.SplitItem(proportion=2, content=heatmap),
                            fl.SplitItem(proportion=1, content=indicator),
                            fl.SplitItem(
                                proportion=2,
                                content=fl.SplitContainer(
                                    direction="row",
                                    items=[
                                        fl.SplitItem(content=state),
                                        fl.SplitItem(content=measurements),
                                    ],
                                ),
                            ),
                        ],
                    ),
                ),
            ],
        )
    )
    import json

    return json.dumps(json.loads(layout.to_json()), indent=2, sort_keys=True) + "\n"

"""Sim + localisation + base planner as separate processes over Zenoh: navigate around
an obstacle to a goal; goals that cannot be reached are refused with the right codes."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, Stack
from PIL import Image

from amber.common.bus import ActionClient, Latest, call, subscribe
from amber.common.errors import RemoteError
from amber.common.geometry import SE2, wrap_angle
from amber.common.messages.base_planner import (
    NavigateFeedback,
    NavigateGoal,
    NavigateResult,
    PlanRequest,
)
from amber.common.messages.core import Odometry, PoseWithCovariance, Twist
from amber.common.messages.core import Path as PathMsg

pytestmark = pytest.mark.integration

CLOSED_OFF = (1.2, 1.2)
"""Centre of a square the planner's map walls off (the real room is open there)."""


def planner_map(tmp_path: Path) -> Path:
    """default_room's map with a closed ring of occupied cells around ``CLOSED_OFF``."""
    meta = (ROOT / "maps" / "default_room.yaml").read_text()
    image = np.array(Image.open(ROOT / "maps" / "default_room.pgm"))
    res, ox, oy = 0.05, -0.525, -0.525
    h = image.shape[0]

    def pixel(x: float, y: float) -> tuple[int, int]:
        return h - 1 - int((y - oy) / res), int((x - ox) / res)

    r0, c0 = pixel(CLOSED_OFF[0] - 0.95, CLOSED_OFF[1] + 0.95)
    r1, c1 = pixel(CLOSED_OFF[0] + 0.95, CLOSED_OFF[1] - 0.95)
    ring = np.zeros(image.shape, dtype=bool)
    ring[r0 : r1 + 1, c0 : c1 + 1] = True
    ring[r0 + 2 : r1 - 1, c0 + 2 : c1 - 1] = False
    image[ring] = 0
    Image.fromarray(image).save(tmp_path / "closed.pgm")
    (tmp_path / "closed.yaml").write_text(meta.replace("default_room.pgm", "closed.pgm"))
    return tmp_path / "closed.yaml"


def test_navigate_around_obstacle_and_refuse_unreachable(stack: Stack, tmp_path: Path) -> None:
    map_path = planner_map(tmp_path)
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "2")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3.0", "2.5", "0.0"
    )
    stack.start("base_planner", "--map", str(map_path))
    for service in ("sim", "localization", "base_planner"):
        stack.wait_alive(service)
    keys = stack.keys
    session = stack.session
    pose: Latest[PoseWithCovariance] = Latest()
    truth: Latest[Odometry] = Latest()
    path: Latest[PathMsg] = Latest()
    commands: Latest[Twist] = Latest()
    subs = [
        subscribe(session, keys.localization_pose, PoseWithCovariance, pose),
        subscribe(session, keys.sim_ground_truth, Odometry, truth),
        subscribe(session, keys.base_planner_path, PathMsg, path),
        subscribe(session, keys.sim_cmd_base_velocity, Twist, commands),
    ]
    pose.wait(timeout=30.0)
    # the planner has its own subscription: wait until it has a pose and answers plans
    deadline = time.monotonic() + 30.0
    while True:
        try:
            call(
                session,
                keys.base_planner_srv_plan,
                PlanRequest(goal=SE2(4.0, 3.5, 0.0).to_pose()),
                PathMsg,
            )
            break
        except RemoteError as exc:
            if exc.code != "localization_stale" or time.monotonic() > deadline:
                raise
    client: ActionClient[NavigateResult] = ActionClient(
        session, keys.base_planner_navigate, NavigateResult
    )

    # refused at once, with the code saying why
    cases = [
        (SE2(*CLOSED_OFF, 0.0), "goal_unreachable"),
        (SE2(4.2, 1.2, 0.0), "goal_in_obstacle"),  # inside the cylinder
        (SE2(30.0, 2.0, 0.0), "goal_off_map"),
    ]
    for goal, code in cases:
        t0 = time.monotonic()
        with pytest.raises(RemoteError) as refused:
            client.send(NavigateGoal(goal=goal.to_pose()))
        assert refused.value.code == code
        assert time.monotonic() - t0 < 2.0
        with pytest.raises(RemoteError) as plan_error:
            call(session, keys.base_planner_srv_plan, PlanRequest(goal=goal.to_pose()), PathMsg)
        assert plan_error.value.code == code

    # around the cylinder at (4.2, 1.2), r = 0.25: the straight line passes 0.5 m from it
    goal = SE2(5.2, 0.9, 0.0)
    goal_id = client.send(
        NavigateGoal(goal=goal.to_pose(), xy_tolerance=0.03, yaw_tolerance=math.radians(1.0))
    )
    status = client.wait(goal_id, timeout=120.0)
    assert status.state == "succeeded", (status.error_code, status.error_message)
    result = client.result(status)
    assert result.position_error < 0.03
    assert abs(result.yaw_error) < math.radians(1.0)
    assert result.final_reversals <= 1
    plan = path.wait(timeout=5.0)
    xy = np.array([[p.position.x, p.position.y] for p in plan.poses])
    assert np.min(np.hypot(xy[:, 0] - 4.2, xy[:, 1] - 1.2)) > 0.25 + 0.325
    # against ground truth: the localisation error is part of the budget here
    final = SE2.from_pose(truth.wait(lambda m: m.stamp >= result.stamp, timeout=10.0).pose.pose)
    assert math.hypot(final.x - goal.x, final.y - goal.y) < 0.06
    assert abs(wrap_angle(final.yaw - goal.yaw)) < math.radians(2.0)
    # the goal ended with a zero command (it may arrive just after the result reply)
    commands.wait(
        lambda c: c.stamp >= result.stamp and (c.linear_x, c.angular_z) == (0.0, 0.0), timeout=5.0
    )

    # cancel: a goal across the room is stopped on request, with a zero command
    feedback: Latest[NavigateFeedback] = Latest()
    subs.append(subscribe(session, keys.base_planner_navigate.feedback, NavigateFeedback, feedback))
    goal_id = client.send(NavigateGoal(goal=SE2(2.5, 3.8, math.pi).to_pose()))
    feedback.wait(
        lambda f: f.goal_id == goal_id and f.state == "follow" and abs(f.linear) > 0.05,
        timeout=30.0,
    )
    client.cancel(goal_id)
    status = client.wait(goal_id, timeout=10.0)
    assert status.state == "canceled"
    stopped_at = commands.wait(lambda c: (c.linear_x, c.angular_z) == (0.0, 0.0), timeout=5.0).stamp
    # no motion command after the stop, and the base comes to rest (sim watchdog or braking)
    rest = truth.wait(
        lambda m: m.stamp > stopped_at + 1.5 and abs(m.twist.twist.linear.x) < 0.01, timeout=20.0
    )
    assert rest.stamp > stopped_at
    last = commands.get()
    assert last is not None and (last.linear_x, last.angular_z) == (0.0, 0.0)
    del subs

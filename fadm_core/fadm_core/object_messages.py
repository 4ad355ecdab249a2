"""Conversions between many objects' poses and motions and the fadm_msgs messages that carry
them with their ids (`objects/poses`, `objects/motions`). No node machinery.

A message whose ids repeat, or whose numbers are not finite, is refused whole (ValueError with
the reason): a pose source or a controller that sends such a thing is broken, and acting on
the rest of it would hide that.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from numpy.typing import NDArray

from fadm_core.arrays import FloatArray
from fadm_core.messages import FRAME
from fadm_msgs.msg import ObjectMotion, ObjectMotions, ObjectPose, ObjectPoses

Pose = tuple[float, float, float]


def poses_to_msg(stamp: TimeMsg, poses: Mapping[int, Pose]) -> ObjectPoses:
    """`objects/poses`: (x, y m, yaw rad) by object id, in the `table` frame."""
    msg = ObjectPoses()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME
    msg.objects = [
        ObjectPose(id=ident, x=float(x), y=float(y), yaw=float(yaw)) for ident, (x, y, yaw) in poses.items()
    ]
    return msg


def poses_from_msg(msg: ObjectPoses) -> dict[int, Pose]:
    """The poses of an `objects/poses` message by id; ValueError for another frame, a repeated
    id or a number that is not finite."""
    _check_frame(msg.header.frame_id)
    poses: dict[int, Pose] = {}
    for item in msg.objects:
        pose = (item.x, item.y, item.yaw)
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"object {item.id}: pose {pose} is not finite")
        if item.id in poses:
            raise ValueError(f"object {item.id} appears twice")
        poses[item.id] = pose
    return poses


def motions_to_msg(
    stamp: TimeMsg, ids: list[int], poses: FloatArray, twists: FloatArray, moving: NDArray[np.bool_]
) -> ObjectMotions:
    """`objects/motions`: for each object of `ids`, the pose ((m, 3)) its twist ((m, 3): centre
    velocity m/s, yaw rate rad/s) is about, and whether it moves ((m,) bool)."""
    msg = ObjectMotions()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME
    msg.objects = [
        ObjectMotion(
            id=ident, x=pose[0], y=pose[1], yaw=pose[2], vx=twist[0], vy=twist[1], omega=twist[2], moving=go
        )
        for ident, pose, twist, go in zip(ids, poses.tolist(), twists.tolist(), moving.tolist(), strict=True)
    ]
    return msg


def motions_from_msg(msg: ObjectMotions) -> tuple[list[int], FloatArray, FloatArray, NDArray[np.bool_]]:
    """(ids, poses (m, 3), twists (m, 3), moving (m,)) of an `objects/motions` message;
    ValueError as for `poses_from_msg`."""
    _check_frame(msg.header.frame_id)
    items = msg.objects
    ids = [item.id for item in items]
    if len(set(ids)) != len(ids):
        raise ValueError("an object appears twice")
    values = np.array([(m.x, m.y, m.yaw, m.vx, m.vy, m.omega) for m in items], dtype=float).reshape(-1, 6)
    if not np.isfinite(values).all():
        raise ValueError("a pose or twist is not finite")
    return ids, values[:, :3], values[:, 3:], np.array([m.moving for m in items], dtype=bool)


def _check_frame(frame: str) -> None:
    if frame not in ("", FRAME):
        raise ValueError(f"frame {frame!r} is not {FRAME}")

"""`fadm calibrate`: the camera's pose over the table from markers at known places on it.

Lay the markers of a `--markers` file flat on the table (its format below), and give one frame
of them: `--image FILE` (any image OpenCV reads), or, without it, the next frame on
`camera/image_raw`. Intrinsics: `--intrinsics FILE` (a ROS camera_info YAML, as
camera_calibration and OpenCV's ChArUco calibration samples write: image_width, image_height,
camera_matrix.data, distortion_coefficients.data), else the CameraInfo heard with the frame
(live), else the `camera` section of config/fadm.yaml. Writes the extrinsics file (`--out`,
default config/camera_extrinsics.yaml) that marker_pose and the sim read, and prints the
camera's centre and the reprojection error.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import yaml
from sensor_msgs.msg import CameraInfo, Image

from fadm_control.tools import EXIT_NO_GRAPH, EXIT_OK, ToolError, probe
from fadm_core import yaml_files
from fadm_core.camera_geometry import MarkerLayout, PinholeCamera, write_extrinsics
from fadm_core.config import node_defaults
from fadm_core.params_file import default_config_path
from fadm_core.vision_config import Intrinsics
from fadm_drivers.marker_pose_node import image_array
from fadm_drivers.vision.calibration import calibrate
from fadm_drivers.vision.marker_pose import BadImageError

MARKERS_FORMAT = """\
markers file (YAML):
  dictionary: DICT_4X4_50
  size: 0.14           # m, outer edge of the black border
  height: 0.0          # m, of the plane they lie on (the table: 0)
  markers:             # id: [x m, y m, yaw rad] in table
    10: [-0.6, -0.6, 0.0]
    11: [0.6, -0.6, 0.0]
    12: [0.0, 0.6, 0.0]"""
LIVE_TIMEOUT = 10.0  # s to wait for a frame


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--markers", type=Path, required=True, help="the markers' places on the table")
    parser.add_argument("--image", type=Path, help="a frame of them (default: the next on camera/image_raw)")
    parser.add_argument(
        "--intrinsics", type=Path, help="camera_info YAML (default: CameraInfo, else fadm.yaml)"
    )
    parser.add_argument(
        "--out", type=Path, help="extrinsics file to write (default: config/camera_extrinsics.yaml)"
    )


def read_markers(path: Path) -> MarkerLayout:
    try:
        document = yaml_files.load(path.read_text())
        places = {int(k): [float(v) for v in place] for k, place in document["markers"].items()}
        if any(len(place) != 3 for place in places.values()):
            raise ValueError("each marker needs [x, y, yaw]")
        ids = tuple(places)
        table = np.array([places[i] for i in ids])
        return MarkerLayout(
            str(document["dictionary"]),
            ids,
            float(document["size"]),
            table[:, :2],
            table[:, 2],
            float(document.get("height", 0.0)),
        )
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ToolError(f"{path}: not a markers file ({exc})\n{MARKERS_FORMAT}") from exc


def read_intrinsics(path: Path) -> Intrinsics:
    try:
        document = yaml_files.load(path.read_text())
        k = np.asarray(document["camera_matrix"]["data"], dtype=float).reshape(3, 3)
        d = np.zeros(5)
        given = np.asarray(document["distortion_coefficients"]["data"], dtype=float).reshape(-1)[:5]
        d[: len(given)] = given
        return Intrinsics(int(document["image_width"]), int(document["image_height"]), k, d)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ToolError(f"{path}: not a camera_info YAML file ({exc})") from exc


def from_camera_info(msg: CameraInfo) -> Intrinsics:
    d = np.zeros(5)
    d[: min(5, len(msg.d))] = list(msg.d)[:5]
    return Intrinsics(msg.width, msg.height, np.asarray(msg.k, dtype=float).reshape(3, 3), d)


def live_frame() -> tuple[np.ndarray, Intrinsics | None]:
    with probe("fadm_calibrate") as node:
        images = node.subscribe(Image, "camera/image_raw", 1)
        infos = node.subscribe(CameraInfo, "camera/camera_info", 1)
        deadline = time.monotonic() + LIVE_TIMEOUT
        while images.last() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        frame, info = images.last(), infos.last()
    if frame is None:
        raise ToolError(f"no frame on camera/image_raw within {LIVE_TIMEOUT:g} s", EXIT_NO_GRAPH)
    try:
        return image_array(frame).copy(), None if info is None else from_camera_info(info)
    except BadImageError as exc:
        raise ToolError(f"the frame on camera/image_raw is unusable: {exc}") from exc


def run(args: argparse.Namespace) -> int:
    layout = read_markers(args.markers)
    heard: Intrinsics | None = None
    if args.image is not None:
        image = cv2.imread(str(args.image), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise ToolError(f"{args.image}: not an image OpenCV can read")
    else:
        image, heard = live_frame()
    if args.intrinsics is not None:
        intrinsics = read_intrinsics(args.intrinsics)
    elif heard is not None:
        intrinsics = heard
    else:
        intrinsics = Intrinsics.from_params(node_defaults("camera"))
    camera = PinholeCamera(
        intrinsics.width, intrinsics.height, intrinsics.k, intrinsics.d, np.eye(3), np.zeros(3)
    )
    try:
        found = calibrate(camera, layout, image)
    except (ValueError, BadImageError) as exc:
        raise ToolError(f"calibration failed: {exc}", 1) from exc
    out = args.out or default_config_path().resolve().parent / "camera_extrinsics.yaml"
    centre = found.centre
    write_extrinsics(
        out,
        found.rotation,
        centre,
        note=f"fadm calibrate: {found.markers} markers, reprojection {found.reprojection_rms_px:.3f} px rms",
    )
    print(
        f"camera centre ({centre[0]:.4f}, {centre[1]:.4f}, {centre[2]:.4f}) m from {found.markers} markers, "
        f"reprojection {found.reprojection_rms_px:.3f} px rms; written to {out}"
    )
    return EXIT_OK

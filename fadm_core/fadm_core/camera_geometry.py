"""An overhead camera over the table and the fiducial markers on the object: plain numpy geometry.

Shared by the sim's renderer (fadm_sim.render) and the marker detection (fadm_drivers.vision),
which must agree on every convention:

- Pixel coordinates are OpenCV's: the centre of pixel (column u, row v) is at (u, v), so the
  image spans [-0.5, width - 0.5] x [-0.5, height - 0.5]. A principal point in the image's
  middle is ((width - 1) / 2, (height - 1) / 2).
- The camera's optical frame: z along the optical axis, x to the image's right, y down.
  `rotation` maps optical-frame vectors into `table` (its columns are the optical axes in
  `table`), `centre` is the optical centre in `table` (m). An overhead camera looking down
  with the image's right along table x has the optical axes (1, 0, 0), (0, -1, 0), (0, 0, -1).
- Distortion is ROS's plumb_bob (k1, k2, p1, p2, k3), as in CameraInfo.
- A marker's corners come in OpenCV's order: top-left, top-right, bottom-right, bottom-left
  of the marker's image, which are (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2) in the
  marker's own frame (x to the image's right, y up, z out of the marker towards the viewer).

No OpenCV and no rclpy here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import yaml
from numpy.typing import ArrayLike

from fadm_core import yaml_files
from fadm_core.arrays import FloatArray

# A marker's corners in its own frame, per unit side, in OpenCV's order.
UNIT_CORNERS = np.array([[-0.5, 0.5], [0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]])
# Optical axes of a camera looking straight down, image right along table x, image down along -y.
LOOKING_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def rotation_z(angle: float) -> FloatArray:
    """Rotation by `angle` rad about z, 3x3."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_x(angle: float) -> FloatArray:
    """Rotation by `angle` rad about x, 3x3."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def intrinsics(focal_px: float, width: int, height: int) -> FloatArray:
    """K of a square-pixel camera with its principal point in the image's middle."""
    return np.array(
        [[focal_px, 0.0, (width - 1) / 2.0], [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera: intrinsics `k` (3x3, px), plumb_bob `d` (5), image size (px), and its
    pose in `table`: `rotation` (3x3, optical frame -> table) and `centre` (3, m)."""

    width: int
    height: int
    k: FloatArray
    d: FloatArray
    rotation: FloatArray
    centre: FloatArray

    @classmethod
    def overhead(
        cls,
        width: int,
        height: int,
        focal_px: float,
        centre: ArrayLike,
        rotation: ArrayLike = LOOKING_DOWN,
        d: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> PinholeCamera:
        return cls(
            width,
            height,
            intrinsics(focal_px, width, height),
            np.asarray(d, dtype=float),
            np.asarray(rotation, dtype=float),
            np.asarray(centre, dtype=float),
        )

    def with_pose(self, rotation: ArrayLike, centre: ArrayLike) -> PinholeCamera:
        """The same camera at another pose."""
        return PinholeCamera(
            self.width,
            self.height,
            self.k,
            self.d,
            np.asarray(rotation, dtype=float),
            np.asarray(centre, dtype=float),
        )

    def table_to_optical(self) -> tuple[FloatArray, FloatArray]:
        """(R, t) with p_optical = R p_table + t: OpenCV's rvec/tvec as a matrix."""
        r = self.rotation.T
        return r, -r @ self.centre

    def plane_homography(self, height: float) -> FloatArray:
        """3x3 H mapping (x, y, 1) on the plane z = `height` (m, table) to undistorted pixels."""
        r, t = self.table_to_optical()
        return self.k @ np.column_stack([r[:, 0], r[:, 1], height * r[:, 2] + t])

    def project(self, points: ArrayLike) -> FloatArray:
        """Pixels (N, 2) of table points (N, 3), with distortion. Points behind the camera: NaN."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        r, t = self.table_to_optical()
        optical = p @ r.T + t
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = optical[:, :2] / optical[:, 2:3]
        xn[optical[:, 2] <= 0.0] = np.nan
        return self.pixels_from_normalised(xn)

    def pixels_from_normalised(self, xn: FloatArray) -> FloatArray:
        """Distort normalised image coordinates (N, 2) by plumb_bob and apply K."""
        k1, k2, p1, p2, k3 = self.d
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        k = self.k
        return np.column_stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]])

    def normalised_to_plane(self, xn: FloatArray, height: float) -> FloatArray:
        """Table (x, y) (N, 2) where the rays through undistorted normalised coordinates (N, 2)
        meet the plane z = `height` (m). A ray parallel to the plane or pointing away: NaN."""
        rays = np.column_stack([xn, np.ones(len(xn))]) @ self.rotation.T
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = (height - self.centre[2]) / rays[:, 2]
        reach[~(reach > 0.0)] = np.nan
        return self.centre[:2] + reach[:, None] * rays[:, :2]


@dataclass(frozen=True)
class MarkerLayout:
    """Square markers fixed on the object's top: an ArUco `dictionary` (OpenCV's name, such as
    DICT_4X4_50), their `ids`, side `size` (m, outer edge of the black border), centres (N, 2, m)
    and yaws (N, rad) in the object's body frame, and the `top_height` (m) of the object's top
    above the table's z = 0."""

    dictionary: str
    ids: tuple[int, ...]
    size: float
    centres: FloatArray
    yaws: FloatArray
    top_height: float
    _index: dict[int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        centres = np.asarray(self.centres, dtype=float).reshape(-1, 2)
        yaws = np.asarray(self.yaws, dtype=float).reshape(-1)
        if not len(self.ids) == len(centres) == len(yaws) or not self.ids:
            raise ValueError(
                f"marker layout: {len(self.ids)} ids, {len(centres)} centres and {len(yaws)} yaws; "
                "give one of each per marker, at least one marker"
            )
        if len(set(self.ids)) != len(self.ids):
            raise ValueError(f"marker layout: ids must be distinct, got {list(self.ids)}")
        if not (math.isfinite(self.size) and self.size > 0.0):
            raise ValueError(f"marker layout: size must be > 0 m, got {self.size!r}")
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "yaws", yaws)
        object.__setattr__(self, "_index", {marker: k for k, marker in enumerate(self.ids)})

    def index(self, marker_id: int) -> int | None:
        """Position of `marker_id` in the layout, None for an id not in it."""
        return self._index.get(int(marker_id))

    def corners(self) -> FloatArray:
        """(N, 4, 2): every marker's corners in the body frame (m), OpenCV's order."""
        c, s = np.cos(self.yaws), np.sin(self.yaws)
        local = UNIT_CORNERS * self.size  # (4, 2)
        x = c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
        y = s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
        return np.stack([x, y], axis=-1) + self.centres[:, None, :]


def body_to_table(points: FloatArray, pose: ArrayLike) -> FloatArray:
    """Body-frame points (..., 2, m) in `table` for the object at `pose` (x, y m, yaw rad)."""
    x, y, yaw = (float(v) for v in np.asarray(pose, dtype=float))
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(points)
    out[..., 0] = x + c * points[..., 0] - s * points[..., 1]
    out[..., 1] = y + s * points[..., 0] + c * points[..., 1]
    return out


def write_extrinsics(
    path: str | os.PathLike[str], rotation: ArrayLike, centre: ArrayLike, note: str = ""
) -> None:
    """Write the camera's pose in `table` (see `read_extrinsics` for the format)."""
    r = np.asarray(rotation, dtype=float).reshape(3, 3)
    document = {
        "frame_id": "table",
        "child_frame_id": "camera_optical",
        "centre": [float(v) for v in np.asarray(centre, dtype=float).reshape(3)],
        "rotation": [float(v) for v in r.reshape(9)],
    }
    header = (
        "# The camera's pose in table: optical centre (m) and rotation (optical frame -> table, row-major).\n"
    )
    if note:
        header += "".join(f"# {line}\n" for line in note.splitlines())
    with open(path, "w", encoding="utf-8") as file:
        file.write(header + yaml.safe_dump(document, sort_keys=False, default_flow_style=None))


def read_extrinsics(path: str | os.PathLike[str]) -> tuple[FloatArray, FloatArray]:
    """(rotation 3x3 optical -> table, centre (3,) m) from an extrinsics YAML file:
    `centre: [x, y, z]` and `rotation: [9 values, row-major]`, frame `table`.
    ValueError naming the file when it is not that."""
    with open(path, encoding="utf-8") as file:
        document = yaml_files.load(file)
    try:
        centre = np.asarray(document["centre"], dtype=float).reshape(3)
        rotation = np.asarray(document["rotation"], dtype=float).reshape(3, 3)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"{path}: not a camera extrinsics file (centre: 3 numbers, rotation: 9): {exc}"
        ) from exc
    if document.get("frame_id", "table") != "table":
        raise ValueError(f"{path}: frame_id must be table, got {document.get('frame_id')!r}")
    if not np.isfinite(centre).all() or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
        raise ValueError(f"{path}: the rotation must be orthonormal and the centre finite")
    return rotation, centre


# The sim's camera and the object's markers by default (config/fadm.yaml says the same): a
# 1280x960 camera 1.6 m over the table, looking straight down, seeing the 1.5 m table and the
# object wherever on it; five markers on the object's top, one at its centre and one towards
# each corner, on the 6 mm sheet resting on the 60 mm wheels.
SIM_IMAGE_SIZE = (1280, 960)  # px
SIM_FOCAL_PX = 650.0
SIM_CAMERA_HEIGHT = 1.6  # m over the table's z = 0
MARKER_DICTIONARY = "DICT_4X4_50"
MARKER_IDS = (0, 1, 2, 3, 4)
MARKER_SIZE = 0.14  # m
MARKER_X = (0.0, 0.4, -0.4, -0.4, 0.4)  # m, body frame
MARKER_Y = (0.0, 0.35, 0.35, -0.35, -0.35)  # m, body frame
OBJECT_TOP_HEIGHT = 0.066  # m


def sim_camera() -> PinholeCamera:
    """The sim's default camera."""
    width, height = SIM_IMAGE_SIZE
    return PinholeCamera.overhead(width, height, SIM_FOCAL_PX, (0.0, 0.0, SIM_CAMERA_HEIGHT))


def object_markers() -> MarkerLayout:
    """The default markers on the object."""
    return MarkerLayout(
        MARKER_DICTIONARY,
        MARKER_IDS,
        MARKER_SIZE,
        np.column_stack([MARKER_X, MARKER_Y]),
        np.zeros(len(MARKER_IDS)),
        OBJECT_TOP_HEIGHT,
    )

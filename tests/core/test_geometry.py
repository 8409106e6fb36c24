"""Pinhole projection, intrinsics rescaling and near-plane clipping against hand-computed cases."""

import math

import cv2
import numpy as np
import pytest

from wvn_plugins.core.errors import InputError
from wvn_plugins.core.geometry import PinholeCamera, Pose, check_intrinsics, clip_near, rescale_intrinsics

K = np.array([[500.0, 0.0, 100.0], [0.0, 400.0, 300.0], [0.0, 0.0, 1.0]])  # off-centre for 640 x 480


def looking_along_x(height: float, pitch: float) -> Pose:
    """Optical frame at `height` above the world origin, looking along +x, pitched down by `pitch`."""
    c, s = math.cos(pitch), math.sin(pitch)
    m = np.eye(4)
    m[:3, 0] = (0, -1, 0)  # x right
    m[:3, 1] = (-s, 0, -c)  # y down
    m[:3, 2] = (c, 0, -s)  # z forward
    m[:3, 3] = (0, 0, height)
    return Pose(m)


def test_ground_plane_seen_from_a_pitched_camera():
    h, pitch = 1.0, math.radians(30)
    cam = PinholeCamera(K, (480, 640), looking_along_x(h, pitch))
    ground = np.array([
        [h / math.tan(pitch), 0.0, 0.0],  # where the optical axis meets the ground
        [h / math.tan(pitch), -0.5, 0.0],  # 0.5 m to the right of it, 2 m along the axis
        [1.0, 0.0, 0.0],  # 15 degrees below the axis: tan(45 deg) = h / 1
    ])
    uv, z = cam.project(ground)
    np.testing.assert_allclose(z[:2], [2.0, 2.0])
    np.testing.assert_allclose(uv[0], [100.0, 300.0], atol=1e-9)
    np.testing.assert_allclose(uv[1], [100.0 + 500.0 * 0.5 / 2.0, 300.0], atol=1e-9)
    np.testing.assert_allclose(uv[2], [100.0, 300.0 + 400.0 * (2 - math.sqrt(3))], atol=1e-9)


def test_base_to_camera_chain_matches_the_world_pose():
    T_base_camera = looking_along_x(0.5, math.radians(20))
    T_world_base = Pose.from_xyz_quat([3.0, -1.0, 0.5], [0, 0, math.sin(0.4), math.cos(0.4)])
    cam = PinholeCamera(K, (480, 640), T_world_base @ T_base_camera)
    point_base = np.array([[2.0, 0.3, -0.5]])
    uv_world, _ = cam.project(T_world_base.apply(point_base))
    uv_base, _ = PinholeCamera(K, (480, 640), T_base_camera).project(point_base)
    np.testing.assert_allclose(uv_world, uv_base, atol=1e-9)


def test_footprint_partly_behind_the_camera_is_clipped_at_the_near_plane():
    cam = PinholeCamera(K, (480, 640), looking_along_x(1.0, 0.0))  # horizontal, 1 m up
    square = np.array([[-1.0, 0.5, 0], [1.0, 0.5, 0], [1.0, -0.5, 0], [-1.0, -0.5, 0]])
    polygon = cam.project_polygon(square, near=0.05)
    # ground (x, y, 0) is (-y, 1, x) in the camera: the part x < 0.05 is cut away
    expected = {
        (100 - 500 * 0.5 / 0.05, 300 + 400 / 0.05),
        (100 - 500 * 0.5, 300 + 400.0),
        (100 + 500 * 0.5, 300 + 400.0),
        (100 + 500 * 0.5 / 0.05, 300 + 400 / 0.05),
    }
    got = {tuple(np.round(p, 6)) for p in polygon}
    assert got == {tuple(np.round(p, 6)) for p in expected}
    behind = square - [2.0, 0, 0]  # x in [-3, -1]: wholly behind
    assert cam.project_polygon(behind) is None


def test_clip_keeps_a_polygon_in_front_and_drops_one_behind():
    front = np.array([[0, 0, 1.0], [1, 0, 2.0], [0, 1, 3.0]])
    np.testing.assert_array_equal(clip_near(front, 0.1), front)
    assert len(clip_near(front * [1, 1, -1], 0.1)) == 0
    half = clip_near(np.array([[0, 0, -1.0], [0, 0, 1.0], [1, 0, 1.0], [1, 0, -1.0]]), 0.0)
    np.testing.assert_allclose(half[:, 2].min(), 0.0)
    assert len(half) == 4


def test_off_centre_principal_point_on_a_non_square_image():
    cam = PinholeCamera(K, (480, 640), Pose.identity())
    uv, z = cam.project(np.array([[1.0, -0.5, 4.0]]))
    np.testing.assert_allclose(uv[0], [100 + 500 * 0.25, 300 - 400 * 0.125])
    assert z[0] == 4.0


def test_resize_rescales_each_axis_with_the_pixel_centre_convention():
    K2 = rescale_intrinsics(K, (480, 640), (224, 224))
    sx, sy = 224 / 640, 224 / 480
    np.testing.assert_allclose(K2, [[500 * sx, 0, 100.5 * sx - 0.5], [0, 400 * sy, 300.5 * sy - 0.5], [0, 0, 1]])
    cam = PinholeCamera(K, (480, 640), Pose.identity())
    small = cam.resized((224, 224))
    points = np.array([[1.0, -0.5, 4.0], [-0.3, 0.2, 1.5]])
    uv, _ = cam.project(points)
    uv_small, _ = small.project(points)
    np.testing.assert_allclose(uv_small, (uv + 0.5) * [sx, sy] - 0.5, atol=1e-9)


def test_resize_agrees_with_cv2_resize():
    """A blob drawn where a point projects stays where the rescaled camera projects it."""
    cam = PinholeCamera(K, (480, 640), Pose.identity())
    point = np.array([[0.4, -0.2, 2.0]])
    uv, _ = cam.project(point)
    u, v = uv[0]
    yy, xx = np.mgrid[0:480, 0:640]
    blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 12.0**2)).astype(np.float32)
    small = cv2.resize(blob, (224, 160), interpolation=cv2.INTER_LINEAR)  # (width, height)
    ys, xs = np.mgrid[0:160, 0:224]
    centroid = np.array([(xs * small).sum(), (ys * small).sum()]) / small.sum()
    uv_small, _ = cam.resized((160, 224)).project(point)
    np.testing.assert_allclose(uv_small[0], centroid, atol=0.05)


@pytest.mark.parametrize(
    "bad, words",
    [
        ([[0, 0, 320], [0, 400, 240], [0, 0, 1]], "fx = 0.0"),
        ([[500, 0, 320], [0, -1, 240], [0, 0, 1]], "fy = -1.0"),
        ([[500, 0, 320], [0, 400, 240], [0, 0, 0]], "bottom rows"),
        ([[500, 0, 320], [0, 400, 240], [0, 1, 1]], "bottom rows"),
        ([[500, 0, 320], [0, float("nan"), 240], [0, 0, 1]], "not finite"),
        ([500, 0, 320, 0, 400, 240], "got 6 numbers"),
    ],
)
def test_malformed_or_singular_K_is_rejected(bad, words):
    with pytest.raises(InputError, match=words) as info:
        check_intrinsics(bad, what="cameras.front.K")
    assert "cameras.front.K" in str(info.value)
    with pytest.raises(InputError):
        PinholeCamera(np.asarray(bad), (480, 640), Pose.identity())


def test_resize_to_an_empty_image_is_rejected():
    with pytest.raises(InputError, match="> 0 pixels"):
        rescale_intrinsics(K, (480, 640), (0, 224))


def test_zero_norm_quaternion_is_rejected_with_its_values():
    with pytest.raises(InputError, match=r"zero norm.*\[0, 0, 0, 1\]"):
        Pose.from_xyz_quat([0, 0, 0], [0, 0, 0, 0], what="states.csv row 3")

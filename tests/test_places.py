"""Place recognition for loop closure (mapping/places.py) and the odometry's loops found by it
beyond its search radius. The frames are ray cast here from a wall of random grey blocks."""

from __future__ import annotations

import numpy as np
import pytest

from core.tum import Intrinsics
from mapping.odometry import RGBDOdometry, trajectory_errors
from mapping.places import PlaceRecognizer
from mapping.readers import Frame

W, H = 320, 240
CAMERA = Intrinsics(200.0, 200.0, 159.5, 119.5, W, H)
K = np.array([[CAMERA.fx, 0, CAMERA.cx], [0, CAMERA.fy, CAMERA.cy], [0, 0, 1.0]])
WALL_Z = 2.5  # the wall is the plane z = 2.5 m of the world, facing the camera


def _blocks(seed: int, size: int = 400, block: int = 4) -> np.ndarray:
    """A grey texture of random blocks (corners for ORB), 1 texel = 1 cm of wall."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (size // block, size // block)).astype(np.uint8)
    return np.kron(coarse, np.ones((block, block), np.uint8))


def render(pose: np.ndarray, texture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth of the wall (texture centred on x = y = 0) from camera-to-world ``pose``."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, np.ones_like(u)], -1)
    world = rays @ pose[:3, :3].T
    t = (WALL_Z - pose[2, 3]) / world[..., 2]
    hit = pose[:3, 3] + t[..., None] * world
    n = texture.shape[0]
    col = np.clip(np.floor(hit[..., 0] * 100 + n / 2).astype(int), 0, n - 1)
    row = np.clip(np.floor(hit[..., 1] * 100 + n / 2).astype(int), 0, n - 1)
    grey = texture[row, col]
    depth = (t * 1.0).astype(np.float32)  # rays have z = 1 in the camera: t is the camera depth
    return np.repeat(grey[..., None], 3, axis=2), depth


def pose_at(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    """A camera at ``x`` m along its x axis, turned ``yaw_deg`` about its y axis (the vertical)."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[[0, 0, 2, 2], [0, 2, 0, 2]] = [c, s, -s, c]
    T[0, 3] = x
    return T


def describe(recognizer: PlaceRecognizer, pose: np.ndarray, seed: int = 0):
    rgb, depth = render(pose, _blocks(seed))
    return recognizer.describe(rgb[..., 0], depth)


def test_relative_pose_of_two_views_of_one_wall() -> None:
    """A view 0.3 m to the side and turned 6 degrees: PnP on the ORB matches gives the known
    relative pose within 2 cm and half a degree (a plane 2.5 m away leaves a shift along the
    wall and a turn about its normal barely told apart; the odometry's dense registration
    refines the pose)."""
    places = PlaceRecognizer(K)
    a, b = pose_at(0.0), pose_at(0.3, 6.0)
    T, inliers = places.relative_pose(describe(places, a), describe(places, b))
    assert T is not None and inliers >= 100
    truth = np.linalg.inv(b) @ a  # T_target_source: source camera a in target camera b
    assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < 0.02
    cos = (np.trace(T[:3, :3].T @ truth[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.5


def test_another_place_gives_no_pose() -> None:
    """Another wall (other blocks): a handful of chance matches, no consensus."""
    places = PlaceRecognizer(K)
    T, inliers = places.relative_pose(describe(places, pose_at(0.0), 0), describe(places, pose_at(0.0), 1))
    assert T is None and inliers < places.min_inliers


def test_featureless_views_give_no_pose() -> None:
    places = PlaceRecognizer(K)
    flat = places.describe(np.full((H, W), 128, np.uint8), np.full((H, W), 2.0, np.float32))
    assert len(flat.descriptors) == 0
    assert places.relative_pose(flat, flat) == (None, 0)
    assert places.relative_pose(describe(places, pose_at(0.0)), flat) == (None, 0)


def test_similar_ranks_the_same_place_first() -> None:
    """Among views of three walls, those of the query's own wall look most alike; ``among``
    limits the ranking, ``count`` its length."""
    places = PlaceRecognizer(K)
    for seed in (1, 0, 2):
        for x in (0.0, 0.1):
            places.add(describe(places, pose_at(x), seed))
    query = describe(places, pose_at(0.05), 0)
    assert sorted(places.similar(query, np.arange(6), 2)) == [2, 3]
    assert places.similar(query, np.array([0, 1, 4, 5]), 1)[0] in (0, 1, 4, 5)
    assert places.similar(query, np.array([], np.int64), 3) == []
    assert places.similar(query, np.arange(6), 0) == []


class _SlidingOdometry(RGBDOdometry):
    """An odometry whose every registration is the true motion shifted ``shift`` m along x:
    the estimate slides away from the truth, by more than the loop radius on the way back."""

    def __init__(self, shift: float, **options) -> None:
        super().__init__(CAMERA, scale=1, loop_scale=1, term="color", **options)
        self.shift = np.eye(4)
        self.shift[0, 3] = shift

    def _rgbd(self, frame: Frame) -> np.ndarray:
        return frame.pose

    def register(self, source, target, init: np.ndarray) -> tuple[bool, np.ndarray]:
        self.last_information = np.diag([3e4, 3e4, 3e4, 5e3, 5e3, 5e3])
        return True, np.linalg.inv(target) @ source @ self.shift


@pytest.fixture(scope="module")
def out_and_back() -> tuple[np.ndarray, list[Frame]]:
    """Along the wall 1 m and back, facing it, a keyframe every 0.1 m (0.12 m steps)."""
    xs = np.r_[np.arange(0.0, 1.0, 0.12), np.arange(1.0, -0.01, -0.12)]
    truth = np.stack([pose_at(x) for x in xs])
    texture = _blocks(0)
    frames = [Frame(i, i / 10, *render(T, texture), f"{i}", None, T) for i, T in enumerate(truth)]
    return truth, frames


@pytest.mark.parametrize("place_candidates", [0, 2])
def test_loops_beyond_the_radius_need_place_recognition(out_and_back, place_candidates: int) -> None:
    """Drift of 0.02 m per keyframe (17 % of the distance driven) puts the way back 0.15-0.35 m
    beside the way out, beyond a 0.1 m search radius: without place recognition no loop is
    found and the drift stays; with it the way back is tied to the way out and the trajectory
    is straightened."""
    truth, frames = out_and_back
    odo = _SlidingOdometry(
        0.02,
        max_jump=1.0,  # the turn back is not a tracking failure here
        loop_closure=True,
        loop_radius=0.1,
        loop_max_candidates=1,
        loop_place_candidates=place_candidates,
    )
    online = odo.run(frames)
    final = odo.finish()
    before = trajectory_errors(online.poses, truth)["ate_rmse_m"]
    after = trajectory_errors(final.poses, truth)["ate_rmse_m"]
    assert before > 0.05
    far = [(s, t) for s, t, *_, uncertain in odo.edges if uncertain and s - t > 3]
    if place_candidates == 0:
        assert far == [] and after > 0.5 * before
    else:
        assert len(far) >= 5 and after < 0.3 * before


@pytest.mark.parametrize("max_drift", [0.25, 2.0])
def test_a_look_alike_place_elsewhere_is_not_a_loop(max_drift: float) -> None:
    """The wall's first metre seen again 5 m further on (a repeated texture); the robot drives
    6 m and backs 1 m, the odometry exact. On the way back the look-alike first metre becomes a
    candidate, and the loop PnP finds there claims 5 m of drift over 6 m driven: beyond the
    default bound (0.25 m per m) it is refused; a bound of 2 m per m lets it through."""
    texture, other = _blocks(0), _blocks(1)
    xs = np.r_[np.arange(0.0, 6.0, 0.12), np.arange(6.0, 4.9, -0.12)]
    truth = np.stack([pose_at(x) for x in xs])
    seen = [render(pose_at(x - 5 * (x >= 1)), texture if x < 1 or x >= 5 else other) for x in xs]
    frames = [Frame(i, i / 10, *seen[i], f"{i}", None, T) for i, T in enumerate(truth)]
    odo = _SlidingOdometry(
        0.0,
        max_jump=1.0,
        loop_closure=True,
        loop_radius=0.15,
        loop_max_candidates=0,
        loop_max_drift=max_drift,
    )
    odo.run(frames)
    first_metre = np.flatnonzero(xs < 1).max()
    joined = [(s, t) for s, t, *_, uncertain in odo.edges if uncertain and t <= first_metre < s]
    refused = [
        r
        for r in odo.loop_log
        if "drift_m" in r
        and r["place_inliers"] >= odo.places.min_inliers
        and r["target"] <= first_metre < r["source"]
    ]
    if max_drift == 0.25:
        assert joined == [] and refused and all(4.5 < r["drift_m"] < 5.5 for r in refused)
    else:
        assert len(joined) >= 2

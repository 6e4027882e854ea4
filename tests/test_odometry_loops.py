"""Loop closure of the built-in RGB-D odometry (mapping/odometry.py): pose graph, loop checks,
``finish()``'s trajectory. The frames are ray cast here from a textured box room (96x72 px)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.tum import Intrinsics
from mapping.odometry import RGBDOdometry, _Keyframe, trajectory_errors, unclosed_revisit
from mapping.pipeline import Trajectory, replace_with_final_poses
from mapping.readers import Frame
from tests.test_places import pose_at

W, H = 96, 72
CAMERA = Intrinsics(48.0, 48.0, 47.5, 35.5, W, H)  # 90 x 74 degrees
ROOM = np.array([[-2.5, 2.5], [-1.2, 1.0], [-2.0, 4.0]])  # x, y (down), z (forward): camera at y = 0


def _texture(wall: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smooth grey pattern on one wall: a sum of sines in the wall's own coordinates."""
    rng = np.random.default_rng(wall)
    out = np.full(a.shape, 0.5)
    for _ in range(8):
        fa, fb = rng.uniform(0.3, 1.5, 2) * 2 * np.pi
        pa, pb = rng.uniform(0, 2 * np.pi, 2)
        out += 0.1 * np.sin(fa * a + pa) * np.sin(fb * b + pb)
    return np.clip(out, 0, 1)


def render(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth (camera z) of the room from camera-to-world ``pose``: each ray's exit
    through the box's six walls."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, np.ones_like(u)], -1)
    world = rays @ pose[:3, :3].T
    centre = pose[:3, 3]
    depth, grey = np.full(u.shape, np.inf), np.zeros(u.shape)
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for side in range(2):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (ROOM[axis, side] - centre[axis]) / world[..., axis]
            t = np.where(np.isfinite(t) & (t > 1e-6), t, np.inf)
            hit = centre + np.where(np.isfinite(t), t, 0.0)[..., None] * world
            nearer = t < depth
            depth = np.where(nearer, t, depth)
            grey = np.where(nearer, _texture(2 * axis + side, hit[..., others[0]], hit[..., others[1]]), grey)
    rgb = np.stack([grey, grey**1.2, grey**0.8], -1)
    return (rgb * 255).astype(np.uint8), depth.astype(np.float32)  # rays have z = 1: t is depth


def square(side: float = 0.6, step: float = 0.05) -> np.ndarray:
    """Camera-to-world poses round a square in the floor plane, looking along +z, back to the start."""
    corners = [(0, 0), (side, 0), (side, side), (0, side), (0, 0)]
    points = []
    for (x0, z0), (x1, z1) in zip(corners[:-1], corners[1:]):
        n = int(round(np.hypot(x1 - x0, z1 - z0) / step))
        points += [(x0 + k / n * (x1 - x0), z0 + k / n * (z1 - z0)) for k in range(n)]
    points.append((0.0, 0.0))
    poses = np.stack([np.eye(4)] * len(points))
    poses[:, 0, 3], poses[:, 2, 3] = [p[0] for p in points], [p[1] for p in points]
    return poses


@pytest.fixture(scope="module")
def room_frames() -> tuple[np.ndarray, list[Frame]]:
    truth = square()
    frames = [Frame(i, i / 10, *render(T), f"{i}", None, T) for i, T in enumerate(truth)]
    return truth, frames


# what Open3D's registration of two such frames gives: about 5000 correspondences 2-3 m away
INFORMATION = np.diag([3e4, 3e4, 3e4, 5e3, 5e3, 5e3])


class _DriftingOdometry(RGBDOdometry):
    """A drifting odometry: each frame-to-keyframe registration is the true motion, turned by
    ``bias`` degrees about the vertical and shifted ``shift`` m sideways. The loop registrations
    (``verify_loop``) are Open3D's (photometric term), on the rendered frames."""

    def __init__(self, bias: float, shift: float = 0.01, **options) -> None:
        super().__init__(CAMERA, scale=1, loop_scale=1, term="color", **options)
        self.bias = pose_at(shift, bias)

    def _rgbd(self, frame: Frame) -> np.ndarray:
        return frame.pose  # the "image" a registration sees: the true pose

    def register(self, source, target, init: np.ndarray) -> tuple[bool, np.ndarray]:
        self.last_information = INFORMATION
        return True, np.linalg.inv(target) @ source @ self.bias


def _errors(poses: np.ndarray, truth: np.ndarray) -> float:
    return trajectory_errors(poses, truth)["ate_rmse_m"]


def test_square_loop_with_drift_is_closed(room_frames) -> None:
    """0.4 degrees and 1 cm of drift per keyframe bend the square (the end 18 cm from the start);
    loop edges across the square, verified by registration, are kept and pull it closed."""
    truth, frames = room_frames
    odo = _DriftingOdometry(0.4, loop_closure=True, loop_max_candidates=2)
    online = odo.run(frames)
    final = odo.finish()
    before, after = _errors(online.poses, truth), _errors(final.poses, truth)
    assert odo.failures == 0 and before > 0.03
    assert final.loop_events >= 5 and final.loops_verified >= final.loop_events
    assert after < 0.4 * before
    loops = [(s, t) for s, t, *_, uncertain in odo.edges if uncertain]
    assert max(s - t for s, t in loops) >= 10  # from the square's far side back to its start
    gap = [np.linalg.norm((np.linalg.inv(P[0]) @ P[-1])[:3, 3]) for P in (online.poses, final.poses)]
    assert gap[0] > 0.1 and gap[1] < 0.3 * gap[0]  # the last pose is back at the first


def test_unrelated_frames_are_rejected_and_a_wrong_loop_is_pruned(room_frames) -> None:
    """A registration onto an unrelated view fails the loop check; a wrong loop edge that got
    through (0.5 m off) disagrees with the odometry and the other loop, and the line process
    prunes it."""
    truth, frames = room_frames
    odo = _DriftingOdometry(0.0, 0.0, loop_closure=True, loop_max_candidates=0)
    online = odo.run(frames[:13])  # the first side of the square and the corner, no drift
    # an unrelated view (a bumpy surface, random colours) registered as if it were keyframe 0's place
    rng = np.random.default_rng(3)
    depth = (1.0 + 0.3 * rng.random((H, W))).astype(np.float32)
    stranger = _Keyframe(99, np.eye(4))
    odo._store_images(stranger, Frame(99, 9.9, rng.integers(0, 255, (H, W, 3), np.uint8), depth, "x"))
    odo.keyframes.append(stranger)
    accepted, *_, record = odo.verify_loop(len(odo.keyframes) - 1, 0, np.eye(4))
    assert not accepted and record["fitness"] < odo.loop_min_fitness
    odo.keyframes.pop()
    last = len(odo.keyframes) - 1
    accepted, T, information, record = odo.verify_loop(last, 0)
    assert accepted and record["fitness"] > 0.5
    wrong = np.linalg.inv(odo.keyframes[1].pose) @ odo.keyframes[last].pose @ pose_at(0.5)
    odo.edges += [(last, 0, T, information, True), (last, 1, wrong, information, True)]
    final = odo.finish()
    assert final.loops_verified == 2 and final.loops_pruned == 1 and final.loop_events == 1
    assert _errors(final.poses, truth[:13]) < _errors(online.poses, truth[:13]) + 0.005


def test_finish_trajectory_interface(room_frames) -> None:
    """``finish()`` covers every tracked frame; ``correction`` carries each online pose onto its
    final one; a frame between keyframes rides on its keyframe; the pipeline moves fused
    keyframes with it (``replace_with_final_poses``)."""
    truth, frames = room_frames
    odo = _DriftingOdometry(0.4, loop_closure=True, loop_max_candidates=1)
    traj = Trajectory()
    for frame in frames:
        pose, key = odo.step(frame)
        traj.indices.append(frame.index), traj.timestamps.append(frame.timestamp), traj.poses.append(pose)
        if key:
            traj.keyframes.append(frame.index)
    final = odo.finish()
    assert final.indices.tolist() == traj.indices and final.poses.shape == (len(frames), 4, 4)
    np.testing.assert_allclose(final.online_poses, np.stack(traj.poses))
    assert final.keyframe_indices.tolist() == traj.keyframes and final.states == []
    for i, online in zip(traj.indices, traj.poses):
        C = final.correction(i, online)
        np.testing.assert_allclose(online if C is None else C @ online, final.pose(i), atol=1e-9)
        R = final.pose(i)[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert final.correction(12345, np.eye(4)) is None and final.pose(12345) is None
    kf = {k: n for n, k in enumerate(final.keyframe_indices)}
    between = next(i for i in traj.indices if i not in kf)
    ref = max(k for k in kf if k < between)  # the keyframe it was registered to
    expect = final.keyframe_poses[kf[ref]] @ np.linalg.inv(traj.poses[ref]) @ traj.poses[between]
    np.testing.assert_allclose(final.pose(between), expect, atol=1e-9)
    # the pipeline's re-placement: one chunk of points per fused keyframe
    centre = {i: P[None, :3, 3].astype(np.float32) for i, P in zip(traj.indices, traj.poses)}
    chunks = [SimpleNamespace(keyframe=k, points=centre[k]) for k in traj.keyframes]
    info = replace_with_final_poses(SimpleNamespace(chunks=chunks), traj, final, None)
    assert info["loop_events"] == final.loop_events and info["keyframes_moved_to_final_pose"] > 0
    for chunk in chunks:  # the online camera centre lands on the final one
        np.testing.assert_allclose(chunk.points[0], final.pose(chunk.keyframe)[:3, 3], atol=1e-5)
    np.testing.assert_allclose(np.stack(traj.poses), final.poses)


def test_loop_closure_off_keeps_the_online_poses(room_frames) -> None:
    truth, frames = room_frames
    odo = _DriftingOdometry(0.4)
    online = odo.run(frames)
    final = odo.finish()
    assert final.loop_candidates == 0 and final.loop_events == 0
    np.testing.assert_array_equal(final.poses, online.poses)
    assert all(final.correction(i, P) is None for i, P in zip(online.indices, online.poses))
    assert all(k.gray is None for k in odo.keyframes)  # nothing stored for loops


def _drive(xs: np.ndarray) -> np.ndarray:
    poses = np.repeat(np.eye(4)[None], len(xs), axis=0)
    poses[:, 0, 3] = xs
    return poses


def test_unclosed_revisit_finds_where_an_out_and_back_drive_returns_by_hand() -> None:
    """25 m out along x and back, a pose every 5 cm: coming back to x, the drive has gone
    25 + (25 - x) m, so a place at least 20.02 m of driving earlier (off the 5 cm grid: no
    ties) lies at x' <= 29.98 - x; the first within 1 m is x = 15.45, over x' = 14.5."""
    out = np.arange(0, 25.0001, 0.05)
    i, j, gap, travelled = unclosed_revisit(_drive(np.concatenate([out, out[::-1][1:]])), 1.0, 20.02)
    assert (round(out[i], 2), round(out[::-1][1:][j - len(out)], 2)) == (14.5, 15.45)
    assert gap == pytest.approx(0.95) and travelled == pytest.approx(20.05)
    assert unclosed_revisit(_drive(np.arange(0, 60, 0.05))) is None  # never back
    assert unclosed_revisit(_drive(np.concatenate([out[:160], out[:160][::-1]]))) is None  # 16 m in all


def test_the_map_says_when_the_drive_came_back_and_no_loop_was_closed(caplog) -> None:
    out = np.arange(0, 25.0001, 0.05)
    poses = _drive(np.concatenate([out, out[::-1][1:]]))
    indices = np.arange(len(poses))
    traj = Trajectory(indices=list(indices), poses=list(poses))
    final = SimpleNamespace(indices=indices, poses=poses, loop_events=0, correction=lambda i, p: None)
    info = replace_with_final_poses(SimpleNamespace(chunks=[]), traj, final, None)
    i, j, gap, travelled = unclosed_revisit(poses)
    assert info["unclosed_revisit"] == {"frames": [i, j], "distance_m": round(gap, 3),
                                        "travelled_m": round(travelled, 1)}
    assert 14 < poses[i, 0, 3] < poses[j, 0, 3] < 16 and gap <= 1.0 and travelled >= 20.0
    assert "no loop was closed" in caplog.text and f"frame {i}'s place at frame {j}" in caplog.text
    final.loop_events = 2
    assert "unclosed_revisit" not in replace_with_final_poses(SimpleNamespace(chunks=[]), traj, final, None)

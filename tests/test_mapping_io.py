"""Mapping inputs: TUM association and poses, 7-Scenes, Open3D logs, rosbags, bad input."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from core.tum import Intrinsics, write_file_list, write_trajectory
from mapping.geometry import PoseError
from mapping.odometry import RGBDOdometry, select_keyframes, trajectory_errors, umeyama
from mapping.readers import Frame, interpolate_poses, open_sequence, read_open3d_log


def _write_tum(folder, rgb_t, depth_t, size=(6, 4), gt=None, labels=True, depth_size=None):
    w, h = size
    for sub in ("rgb", "depth", "labels"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    rgb_names = [f"rgb/{t:.6f}.png" for t in rgb_t]
    depth_names = [f"depth/{t:.6f}.png" for t in depth_t]
    for k, name in enumerate(rgb_names):
        cv2.imwrite(str(folder / name), np.full((h, w, 3), k, np.uint8))
        if labels:
            cv2.imwrite(str(folder / "labels" / name.split("/")[1]), np.full((h, w), 1, np.uint8))
    dw, dh = depth_size or size
    for k, name in enumerate(depth_names):
        cv2.imwrite(str(folder / name), np.full((dh, dw), 1000 + k, np.uint16))
    write_file_list(folder / "rgb.txt", np.asarray(rgb_t), rgb_names, "colour")
    write_file_list(folder / "depth.txt", np.asarray(depth_t), depth_names, "depth")
    Intrinsics(5.0, 5.0, w / 2, h / 2, w, h).save(folder / "intrinsics.json")
    if gt is not None:
        write_trajectory(folder / "groundtruth.txt", *gt)
    return folder


def test_tum_association_interpolated_poses_and_labels(tmp_path) -> None:
    rgb_t = [0.0, 0.1, 0.2, 0.3, 0.9]
    depth_t = [0.005, 0.11, 0.19, 0.31]  # 0.9 has no depth within 0.02 s
    gt_t = np.arange(0.0, 0.41, 0.04) + 0.013  # 25 Hz ground truth, off the frame stamps
    poses = np.stack([np.eye(4)] * len(gt_t))
    poses[:, 0, 3] = 2.5 * gt_t
    seq = open_sequence(_write_tum(tmp_path / "s", rgb_t, depth_t, gt=(gt_t, poses)))
    assert seq.kind == "tum" and len(seq) == 4 and seq.has_labels
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.1, 0.2, 0.3])
    # interpolated along x; t = 0 precedes the trajectory by 13 ms: its nearest pose, not extrapolated
    np.testing.assert_allclose(seq.poses[:, 0, 3], [2.5 * 0.013, 0.25, 0.5, 0.75])
    frames = list(seq.frames())
    assert [f.depth[0, 0] for f in frames] == pytest.approx([1.0, 1.001, 1.002, 1.003])
    assert frames[2].rgb[0, 0, 0] == 2 and frames[2].labels[0, 0] == 1


def test_interpolation_leaves_gaps_as_nan() -> None:
    poses = np.stack([np.eye(4)] * 2)
    out = interpolate_poses(np.array([0.0, 5.0, 20.0]), np.array([0.0, 10.0]), poses, max_gap=0.05)
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all() and np.isnan(out[2]).all()


def test_missing_depth_file_is_a_logged_skip(tmp_path, caplog) -> None:
    folder = _write_tum(tmp_path / "s", [0.0, 0.1, 0.2], [0.0, 0.1, 0.2])
    (folder / "depth" / "0.100000.png").unlink()
    with caplog.at_level(logging.WARNING):
        frames = list(open_sequence(folder).frames())
    assert [f.index for f in frames] == [0, 2]
    assert "0.100000.png is missing" in caplog.text


def test_mismatched_sizes_name_the_files(tmp_path) -> None:
    folder = _write_tum(tmp_path / "s", [0.0], [0.0], size=(6, 4), depth_size=(8, 4))
    with pytest.raises(ValueError, match=r"0\.000000\.png is 6x4 but .*0\.000000\.png is 8x4"):
        list(open_sequence(folder).frames())


def test_trajectory_that_is_not_a_rotation_is_refused(tmp_path) -> None:
    folder = _write_tum(tmp_path / "s", [0.0], [0.0])
    (folder / "groundtruth.txt").write_text("0.0 0 0 0 0 0 0 2.0\n")  # quaternion of norm 2
    with pytest.raises(PoseError, match="groundtruth.txt: pose 0 has a quaternion of norm 2"):
        open_sequence(folder)
    seven = tmp_path / "seven"
    seven.mkdir()
    cv2.imwrite(str(seven / "frame-000000.color.png"), np.zeros((4, 6, 3), np.uint8))
    cv2.imwrite(str(seven / "frame-000000.depth.png"), np.zeros((4, 6), np.uint16))
    np.savetxt(seven / "frame-000000.pose.txt", np.diag([2.0, 1.0, 1.0, 1.0]))
    np.savetxt(seven / "camera-intrinsics.txt", [[5, 0, 3], [0, 5, 2], [0, 0, 1]])
    with pytest.raises(PoseError, match="frame-000000.pose.txt: rotation part is not a rotation"):
        open_sequence(seven)


def test_open3d_log_reader(tmp_path) -> None:
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    (tmp_path / "t.log").write_text("0 0 1\n" + "\n".join(" ".join(map(str, r)) for r in T) + "\n")
    ids, poses = read_open3d_log(tmp_path / "t.log")
    assert ids == [0] and np.allclose(poses[0], T)
    (tmp_path / "bad.log").write_text("0 0 1\n1 0 0 0\n")
    with pytest.raises(ValueError, match="blocks of 5 lines"):
        read_open3d_log(tmp_path / "bad.log")


# ------------------------------------------------------------------ rosbags
@pytest.mark.parametrize("version", [1, 2])
def test_rosbag_colour_depth_camera_info_and_poses(tmp_path, version) -> None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image, Info = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"]
    Pose, PoseStamped = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseStamped"]
    Point, Quat, Roi = (
        T["geometry_msgs/msg/Point"],
        T["geometry_msgs/msg/Quaternion"],
        T["sensor_msgs/msg/RegionOfInterest"],
    )
    h, w = 4, 6
    rng = np.random.default_rng(0)
    rgbs = [rng.integers(0, 255, (h, w, 3)).astype(np.uint8) for _ in range(2)]
    depths = [rng.integers(500, 3000, (h, w)).astype(np.uint16) for _ in range(2)]

    def header(k, frame="cam"):
        kw = {"seq": k} if version == 1 else {}
        return Header(**kw, stamp=Time(sec=100 + k, nanosec=0), frame_id=frame)

    def image(k, data, enc, step):
        return Image(
            header=header(k),
            height=h,
            width=w,
            encoding=enc,
            is_bigendian=0,
            step=step,
            data=np.frombuffer(data.tobytes(), np.uint8),
        )

    kmat = np.array([50.0, 0, 3, 0, 50.0, 2, 0, 0, 1])
    names = ("D", "K", "R", "P") if version == 1 else ("d", "k", "r", "p")
    info = Info(
        header=header(0),
        height=h,
        width=w,
        distortion_model="plumb_bob",
        **dict(zip(names, (np.zeros(5), kmat, np.eye(3).ravel(), np.zeros(12)))),
        binning_x=0,
        binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
    path = tmp_path / ("bag.bag" if version == 1 else "bag2")
    if version == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=9)
    with writer:
        c_rgb = writer.add_connection("/camera/color/image_raw", Image.__msgtype__, typestore=store)
        c_depth = writer.add_connection(
            "/camera/aligned_depth_to_color/image_raw", Image.__msgtype__, typestore=store
        )
        c_info = writer.add_connection("/camera/color/camera_info", Info.__msgtype__, typestore=store)
        c_pose = writer.add_connection("/orb_slam3/camera_pose", PoseStamped.__msgtype__, typestore=store)
        ser = store.serialize_ros1 if version == 1 else store.serialize_cdr
        for k in range(2):
            t = (100 + k) * 10**9
            writer.write(c_info, t, ser(info, Info.__msgtype__))
            writer.write(c_rgb, t, ser(image(k, rgbs[k][..., ::-1], "bgr8", 3 * w), Image.__msgtype__))
            writer.write(c_depth, t, ser(image(k, depths[k], "16UC1", 2 * w), Image.__msgtype__))
            pose = Pose(
                position=Point(x=float(k), y=0.0, z=0.0), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)
            )
            writer.write(
                c_pose, t, ser(PoseStamped(header=header(k, "map"), pose=pose), PoseStamped.__msgtype__)
            )
    seq = open_sequence(path)
    assert seq.kind == "rosbag" and len(seq) == 2
    assert (seq.intrinsics.fx, seq.intrinsics.cx, seq.intrinsics.width) == (50.0, 3.0, w)
    np.testing.assert_allclose(seq.poses[:, 0, 3], [0.0, 1.0])
    frames = list(seq.frames())
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.rgb, rgbs[k])
        np.testing.assert_allclose(f.depth, depths[k] / 1000.0, rtol=1e-6)


# ------------------------------------------------------------------ real data and odometry
def test_sevenscenes_and_redwood_readers(shared_data) -> None:
    seven = open_sequence(shared_data / "sevenscenes_redkitchen")
    assert seven.kind == "7scenes" and len(seven) == 300 and seven.intrinsics.fx == 585.0
    frame = next(seven.frames([0]))
    raw = cv2.imread(
        str(shared_data / "sevenscenes_redkitchen" / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED
    )
    assert (frame.depth[raw == 65535] == 0).all() and frame.depth.max() < 10
    np.testing.assert_allclose(frame.pose[:3, :3].T @ frame.pose[:3, :3], np.eye(3), atol=1e-12)
    red = open_sequence(shared_data / "open3d_redwood" / "RGBD")
    assert (
        red.kind == "open3d" and len(red) == 5 and red.intrinsics.cx == 319.5 and red.poses.shape == (5, 4, 4)
    )


def test_odometry_tracks_real_frames(shared_data) -> None:
    """Frame-to-keyframe odometry on 30 real 7-Scenes frames stays within 3 cm of the poses."""
    seq = open_sequence(shared_data / "sevenscenes_redkitchen")
    result = RGBDOdometry(seq.intrinsics, scale=4).run(seq.frames(list(range(0, 60, 2))))
    err = trajectory_errors(result.poses, seq.poses[result.indices], fps=15.0)
    assert result.failures == 0 and err["ate_rmse_m"] < 0.03 and err["frames"] == 30


def test_trajectory_errors_by_hand() -> None:
    rng = np.random.default_rng(5)
    truth = np.stack([np.eye(4)] * 20)
    truth[:, :3, 3] = np.cumsum(rng.normal(0, 0.1, (20, 3)), axis=0)
    moved = np.eye(4)
    moved[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    moved[:3, 3] = [5, -2, 1]
    estimate = np.linalg.inv(moved) @ truth  # the same trajectory in another frame
    err = trajectory_errors(estimate, truth)
    assert err["ate_rmse_m"] < 1e-9 and err["rpe_trans_rmse_m_per_frame"] < 1e-9
    np.testing.assert_allclose(err["alignment"], moved, atol=1e-9)
    estimate[:, 0, 3] += np.where(np.arange(20) % 2, 0.01, -0.01)  # +-1 cm zig-zag
    assert trajectory_errors(estimate, truth)["ate_rmse_m"] == pytest.approx(0.01, rel=0.1)
    np.testing.assert_allclose(umeyama(truth[:, :3, 3], truth[:, :3, 3]), np.eye(4), atol=1e-9)


def test_frame_alignment_fixes_the_roll_of_a_straight_drive() -> None:
    """Positions on a line leave the roll about it free; the camera axes pin it down."""
    truth = np.stack([np.eye(4)] * 10)
    truth[:, 0, 3] = np.linspace(0, 9, 10)  # a straight drive along x
    roll = np.radians(40)
    moved = np.eye(4)
    moved[1:3, 1:3] = [[np.cos(roll), -np.sin(roll)], [np.sin(roll), np.cos(roll)]]
    moved[:3, 3] = [1, 2, 3]
    err = trajectory_errors(np.linalg.inv(moved) @ truth, truth)
    assert err["ate_rmse_m"] < 1e-9  # positions alone fit with any roll...
    np.testing.assert_allclose(err["frame_alignment"], moved, atol=1e-9)  # ...the frames only with this one


def test_keyframe_selection_by_motion() -> None:
    poses = np.stack([np.eye(4)] * 6)
    poses[:, 0, 3] = [0, 0.04, 0.08, 0.12, 0.13, 0.3]
    assert select_keyframes(poses, 0.1, 10.0).tolist() == [0, 3, 5]
    poses[4, :3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # a 90 degree turn
    assert select_keyframes(poses, 0.1, 10.0).tolist() == [0, 3, 4, 5]


class _ScriptedOdometry(RGBDOdometry):
    """Registration results from a script (None = Open3D reports failure), to test the prior."""

    def __init__(self, script: list[np.ndarray | None]) -> None:
        super().__init__(Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24), keyframe_translation=10.0, scale=1)
        self.script, self.guesses = script, []

    def register(self, source, target, init: np.ndarray) -> tuple[bool, np.ndarray]:
        self.guesses.append(init.copy())
        result = self.script[len(self.guesses) - 1] if len(self.guesses) <= len(self.script) else None
        return (False, np.eye(4)) if result is None else (True, result)


def _shift(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_odometry_constant_velocity_prior_and_fallback(caplog) -> None:
    """The guess is the last motion continued; a failed or implausible registration is replaced
    by that guess (logged, counted), so a stalled stretch keeps the robot moving."""
    frame = Frame(0, 0.0, np.full((24, 32, 3), 128, np.uint8), np.ones((24, 32), np.float32), "f", None, None)
    # frames 1, 2 register at 5 cm per frame; frame 3 fails twice (prior and identity retry);
    # frame 4 "jumps" 2 m from its guess
    odo = _ScriptedOdometry([_shift(0.05), _shift(0.10), None, None, _shift(2.2)])
    with caplog.at_level(logging.WARNING):
        xs = [odo.step(frame)[0][0, 3] for _ in range(5)]
    np.testing.assert_allclose(xs, [0.0, 0.05, 0.10, 0.15, 0.20], atol=1e-12)
    np.testing.assert_allclose(odo.guesses[1][0, 3], 0.10)  # frame 2 starts at frame 1 + velocity
    assert odo.failures == 2 and "implausible jump" in caplog.text
    with pytest.raises(ValueError, match="term"):
        RGBDOdometry(Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24), term="icp")


def _turn(x: float, degrees: float) -> np.ndarray:
    T = _shift(x)
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def test_odometry_rejects_a_turn_far_from_the_prior() -> None:
    """A registration 8 degrees off the constant-velocity guess (a lock onto the neighbouring
    bed row) is replaced by the guess; one 3 degrees off (a turn starting at 30 deg/s, 10 Hz)
    is kept. Both lie inside the old 20 degree bound."""
    frame = Frame(0, 0.0, np.full((24, 32, 3), 128, np.uint8), np.ones((24, 32), np.float32), "f", None, None)
    # frame 4 registers to frame 3, which became the keyframe when it was replaced
    odo = _ScriptedOdometry([_shift(0.05), _shift(0.10), _turn(0.15, 8.0), _turn(0.05, 3.0)])
    poses = [odo.step(frame)[0] for _ in range(5)]
    np.testing.assert_allclose(poses[3], _shift(0.15), atol=1e-12)  # the guess replaced the 8 degree turn
    np.testing.assert_allclose(poses[4], _shift(0.15) @ _turn(0.05, 3.0), atol=1e-12)
    assert odo.failures == 1

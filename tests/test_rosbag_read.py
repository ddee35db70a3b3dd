"""Reading ROS bags: rosbag1 and rosbag2 (sqlite3, MCAP) written here with rosbags, synthetic
scans of a 6 m x 4 m box computed analytically, parsed exactly and mapped where the box is;
header-stamp ordering, duplicates, the IMU rotation prior, odometry, and the bad inputs."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from maps.errors import BadInputError
from nav.slam.carmen import CarmenLog
from nav.slam.offline import SlamConfig, align_se2, run_slam
from sim.cli import main
from sim.rosbag_io import (
    BagReader,
    read_magnetic,
    read_range,
    read_scan_log,
    read_tf,
    run_bag_slam,
)

ROOM = (6.0, 4.0)  # [m] the box: x in [0, 6], y in [0, 4]
ANGLE_MIN = -2.0  # [rad]
ANGLE_INC = 0.01  # [rad]
N_BEAMS = 401  # [-] 4 rad field of view
RANGE_MIN = 0.05  # [m]
RANGE_MAX = 5.0  # [m] the box diagonal (7.2 m) is longer: some beams have no return


def box_ranges(pose: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(n,) exact ranges [m] from a pose (x, y, yaw) inside the box to its walls."""
    a = pose[2] + angles
    dx, dy = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (ROOM[0] - pose[0]) / dx, -pose[0] / dx)
        ty = np.where(dy > 0, (ROOM[1] - pose[1]) / dy, -pose[1] / dy)
    return np.minimum(np.where(np.isfinite(tx), tx, np.inf), np.where(np.isfinite(ty), ty, np.inf))


T0 = 100.0  # [s] first stamp


def yaw_of(t: np.ndarray) -> np.ndarray:
    """Heading [rad] at times t [s] (a hovering vehicle turns independently of its path)."""
    tau = t - T0
    return 0.8 * tau + 0.3 * np.sin(2.0 * tau)


def yaw_rate_of(t: np.ndarray) -> np.ndarray:
    """d yaw / dt [rad/s]."""
    return 0.8 + 0.6 * np.cos(2.0 * (t - T0))


def trajectory(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n,) stamps [s] at 10 Hz and (n, 3) poses on an ellipse inside the box."""
    t = T0 + 0.1 * np.arange(n)
    s = np.linspace(0.0, 1.6 * np.pi, n)
    x, y = 3.0 + 1.6 * np.cos(s), 2.0 + 0.9 * np.sin(s)
    return t, np.column_stack([x, y, yaw_of(t)])


def sensor_ranges(pose: np.ndarray) -> np.ndarray:
    """Ranges as a ROS driver reports them: +inf beyond range_max (REP 117), float32."""
    angles = ANGLE_MIN + ANGLE_INC * np.arange(N_BEAMS)
    r = box_ranges(pose, angles)
    return np.where(r > RANGE_MAX, np.inf, r).astype(np.float32)


class BagBuilder:
    """Writes the test bags (rosbag1 or rosbag2) with the types of the matching ROS store."""

    def __init__(self, path: Path, kind: str) -> None:
        self.kind = kind
        self.ros1 = kind == "bag1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # rosbags' Noetic store lacks tf2_msgs; a ROS 1 bag embeds its definition
            tf = "geometry_msgs/TransformStamped[] transforms"
            self.ts.register(get_types_from_msg(tf, "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types
        if self.ros1:
            self.w = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns: dict[str, object] = {}

    def header(self, stamp: float, frame: str):
        ns = int(round(stamp * 1e9))
        t = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=t, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=t, frame_id=frame)

    def write(self, topic: str, msgtype: str, msg, receive_s: float) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        data = (self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr)(msg, msgtype)
        self.w.write(self.conns[topic], int(round(receive_s * 1e9)), data)

    def scan(self, topic: str, stamp: float, ranges: np.ndarray, receive_s: float) -> None:
        m = self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(stamp, "laser"), angle_min=ANGLE_MIN,
            angle_max=ANGLE_MIN + (N_BEAMS - 1) * ANGLE_INC, angle_increment=ANGLE_INC,
            time_increment=0.0, scan_time=0.1, range_min=RANGE_MIN, range_max=RANGE_MAX,
            ranges=ranges, intensities=np.zeros(0, np.float32),
        )  # fmt: skip
        self.write(topic, "sensor_msgs/msg/LaserScan", m, receive_s)

    def vec(self, v) -> object:
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def imu(self, stamp: float, wz: float) -> None:
        q = self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        cov = np.zeros(9)
        cov[0] = -1.0
        m = self.T["sensor_msgs/msg/Imu"](
            header=self.header(stamp, "imu"), orientation=q, orientation_covariance=cov,
            angular_velocity=self.vec((0.0, 0.0, wz)), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vec((0.0, 0.0, 9.81)),
            linear_acceleration_covariance=np.zeros(9),
        )  # fmt: skip
        self.write("/imu", "sensor_msgs/msg/Imu", m, stamp + 0.003)

    def odom(self, stamp: float, pose: np.ndarray) -> None:
        T = self.T
        q = T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(pose[2] / 2), w=math.cos(pose[2] / 2)
        )
        p = T["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0)
        m = T["nav_msgs/msg/Odometry"](
            header=self.header(stamp, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q),
                covariance=np.eye(6).reshape(-1) * 0.01),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=self.vec((0, 0, 0)),
                                                    angular=self.vec((0, 0, 0))),
                covariance=np.zeros(36)),
        )  # fmt: skip
        self.write("/odom", "nav_msgs/msg/Odometry", m, stamp)

    def close(self) -> None:
        self.w.close()


KINDS = ["bag1", "sqlite3", "mcap"]


def _path(tmp_path: Path, kind: str, name: str = "room") -> Path:
    return tmp_path / (f"{name}.bag" if kind == "bag1" else name)


@pytest.mark.parametrize("kind", KINDS)
def test_scans_parsed_exactly_in_header_stamp_order(tmp_path: Path, kind: str) -> None:
    """Scans received out of order and one twice come out sorted by header stamp, once each,
    with their beam geometry; +inf and > range_max are no return, nan and < range_min invalid."""
    stamps, poses = trajectory(12)
    b = BagBuilder(_path(tmp_path, kind), kind)
    sent = [sensor_ranges(p) for p in poses]
    sent[4][7] = np.nan  # an erroneous beam
    sent[4][8] = 0.01  # below range_min
    sent[4][9] = 5.5  # above range_max, finite
    # receive order: 0 1 2 5 3 4 6 ... (two late), scan 6 received twice
    order = [0, 1, 2, 5, 3, 4, 6, 6, 7, 8, 9, 10, 11]
    for j, k in enumerate(order):
        b.scan("/scan", stamps[k], sent[k], 200.0 + 0.1 * j)
    b.close()
    log = read_scan_log(_path(tmp_path, kind))
    assert len(log) == 12 and log.scan_topic == "/scan"
    assert np.allclose(log.stamps, stamps, atol=1e-9)
    assert log.n_duplicates == 1 and log.n_out_of_order == 1
    for k in range(12):
        want = sent[k].astype(float)
        got = log.ranges[k].astype(float)
        if k == 4:
            assert np.isnan(got[7]) and np.isnan(got[8]) and got[9] == np.inf
            got, want = np.delete(got, [7, 8, 9]), np.delete(want, [7, 8, 9])
        assert np.array_equal(got, want), k
    scan = log.scan(4)
    assert scan.angle_min == pytest.approx(ANGLE_MIN) and scan.ranges.shape == (N_BEAMS,)
    assert scan.angle_increment == pytest.approx(ANGLE_INC)
    assert (scan.range_min, scan.range_max) == pytest.approx((RANGE_MIN, RANGE_MAX))
    assert np.isnan(scan.ranges[[7, 8, 9]]).all()  # nav.msgs: nan = no return
    beyond = np.concatenate([np.isinf(r) for r in sent])
    assert beyond.sum() > 0
    assert np.isnan(np.concatenate([log.scan(k).ranges for k in range(12)])[beyond]).all()


@pytest.mark.parametrize("kind", ["bag1", "mcap"])
def test_box_is_mapped_where_it_is(tmp_path: Path, kind: str) -> None:
    """60 scans around the box with a 100 Hz IMU: the integrated gyro gives the yaw steps, the
    SLAM trajectory matches the truth and the mapped walls lie on the box."""
    stamps, poses = trajectory(60)
    b = BagBuilder(_path(tmp_path, kind), kind)
    rng = np.random.default_rng(3)
    for k, p in enumerate(poses):
        r = sensor_ranges(p)
        r = np.where(np.isfinite(r), r + rng.normal(0, 0.005, r.shape), r).astype(np.float32)
        b.scan("/scan", stamps[k], r, stamps[k] + 0.02)
    for t in T0 + 0.01 * np.arange(10 * len(stamps) - 9):
        b.imu(t, float(yaw_rate_of(t)))
    b.close()
    log = read_scan_log(_path(tmp_path, kind))
    assert log.has_imu() and log.imu_topic == "/imu"
    # the integrated gyro yaw recovers the true yaw increments (trapezoid error ~1e-6 rad)
    assert np.allclose(np.diff(log.imu_yaw), np.diff(poses[:, 2]), atol=1e-5)
    res = run_bag_slam(log, SlamConfig(max_range_m=RANGE_MAX), use_imu=True)
    rot, t = align_se2(res.poses[:, :2], poses[:, :2])
    err = np.linalg.norm(res.poses[:, :2] @ rot.T + t - poses[:, :2], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.03
    g = res.grid
    iy, ix = np.nonzero(g.occupied_mask())
    assert ix.size > 200
    xy = (np.column_stack([ix, iy]) + 0.5) * g.resolution + np.array(g.origin[:2])
    w = xy @ rot.T + t  # map cells in the box's frame
    wall_dist = np.minimum.reduce([np.abs(w[:, 0]), np.abs(w[:, 0] - ROOM[0]),
                                   np.abs(w[:, 1]), np.abs(w[:, 1] - ROOM[1])])  # fmt: skip
    assert np.mean(wall_dist < 0.1) > 0.97
    # and every wall is there: points along the walls have an occupied cell within 0.1 m
    s = np.linspace(0.2, 0.8, 7)
    zero = np.zeros_like(s)
    wall_pts = np.concatenate([
        np.column_stack([ROOM[0] * s, zero]), np.column_stack([ROOM[0] * s, zero + ROOM[1]]),
        np.column_stack([zero, ROOM[1] * s]), np.column_stack([zero + ROOM[0], ROOM[1] * s]),
    ])  # fmt: skip
    d = np.min(np.linalg.norm(wall_pts[:, None, :] - w[None, :, :], axis=2), axis=1)
    assert np.all(d < 0.1)


def test_a_laser_only_bag_takes_the_carmen_logs_way(tmp_path: Path) -> None:
    """Without an IMU or odometry a bag's scans go through the laser-only front end of a CARMEN
    log (poses decided late among tracked hypotheses): the same poses, to the bit, as the same
    scans given to run_slam, and not those of the single front end."""
    stamps, poses = trajectory(30)
    b = BagBuilder(tmp_path / "laser", "mcap")
    for k, p in enumerate(poses):
        b.scan("/scan", stamps[k], sensor_ranges(p), stamps[k])
    b.close()
    log = read_scan_log(tmp_path / "laser")
    assert not log.has_imu() and not log.has_odometry()
    cfg = SlamConfig(max_range_m=RANGE_MAX, min_range_m=RANGE_MIN)
    carmen = CarmenLog(
        path="same scans", stamps=log.stamps, ranges=log.ranges, poses=poses,
        odom_poses=np.zeros((len(log), 3)), odom=np.zeros((0, 4)), angle_min=log.angle_min,
        angle_increment=log.angle_increment, range_max=log.range_max, kind="ROBOTLASER1",
    )  # fmt: skip
    bag = run_bag_slam(log, cfg)
    assert np.array_equal(bag.poses, run_slam(carmen, cfg).poses)
    single = run_bag_slam(log, dataclasses.replace(cfg, front_end_tracks=1))
    assert not np.array_equal(bag.poses, single.poses)
    rot, t = align_se2(bag.poses[:, :2], poses[:, :2])
    assert np.sqrt(np.mean(np.sum((bag.poses[:, :2] @ rot.T + t - poses[:, :2]) ** 2, 1))) < 0.02


def test_imu_rotation_prior_keeps_track_of_fast_turns(tmp_path: Path) -> None:
    """Yaw swinging +-4 rad at 0.5 Hz (up to 1.24 rad between scans, beyond the matcher's
    recovery window): with the gyro prior the SLAM follows, laser-only it loses track."""
    n = 50
    stamps = T0 + 0.1 * np.arange(n)
    tau = stamps - T0
    w = 2 * np.pi * 0.5  # [rad/s]
    poses = np.column_stack(
        [2.0 + 2.0 * tau / tau[-1], 2.0 + 0.3 * np.sin(tau), 4 * np.sin(w * tau)]
    )
    b = BagBuilder(tmp_path / "spin", "mcap")
    for k, p in enumerate(poses):
        b.scan("/scan", stamps[k], sensor_ranges(p), stamps[k])
    for t in T0 + 0.01 * np.arange(10 * n - 9):
        b.imu(t, 4 * w * math.cos(w * (t - T0)))
    b.close()
    log = read_scan_log(tmp_path / "spin")
    cfg = SlamConfig(max_range_m=RANGE_MAX)

    def ate_and_yaw_error(use_imu: bool) -> tuple[float, float]:
        res = run_bag_slam(log, cfg, use_imu=use_imu)
        rot, t = align_se2(res.poses[:, :2], poses[:, :2])
        err = np.linalg.norm(res.poses[:, :2] @ rot.T + t - poses[:, :2], axis=1)
        dyaw = np.angle(np.exp(1j * (np.diff(res.poses[:, 2]) - np.diff(poses[:, 2]))))
        return float(np.sqrt(np.mean(err**2))), float(np.abs(dyaw).max())

    ate, yaw_err = ate_and_yaw_error(True)
    assert ate < 0.02 and yaw_err < 0.02
    ate, yaw_err = ate_and_yaw_error(False)
    assert ate > 0.3 and yaw_err > 1.0


def test_odometry_only_when_asked(tmp_path: Path) -> None:
    stamps, poses = trajectory(8)
    b = BagBuilder(tmp_path / "o", "mcap")
    for k, p in enumerate(poses):
        b.scan("/scan", stamps[k], sensor_ranges(p), stamps[k])
    for k in range(0, 8, 2):  # odometry at 5 Hz, offset by 0.05 s from the scans
        b.odom(stamps[k] + 0.05, poses[k])
    b.close()
    plain = read_scan_log(tmp_path / "o")
    assert not plain.has_odometry() and plain.odom_topic is None
    log = read_scan_log(tmp_path / "o", use_odometry=True)
    assert log.has_odometry() and log.odom_topic == "/odom"
    assert log.odom.shape == (4, 4)
    # scan 2 (stamp t2) lies between odometry at t0+0.05 and t2+0.05: linear interpolation
    f = (stamps[2] - stamps[0] - 0.05) / 0.2
    want = poses[0, :2] + f * (poses[2, :2] - poses[0, :2])
    assert np.allclose(log.odom_poses[2, :2], want, atol=1e-9)


def test_tf_range_and_magnetic_field_from_rosbag1(tmp_path: Path) -> None:
    """ROS 1 names are normalised; tf per frame pair, Range outside its limits -> nan, tesla
    -> microtesla."""
    b = BagBuilder(tmp_path / "s.bag", "bag1")
    T = b.T
    for k in range(3):
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=b.header(1.0 + k, "map"), child_frame_id="base_link",
            transform=T["geometry_msgs/msg/Transform"](
                translation=b.vec((k, 2 * k, 0.5)),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.25 * k),
                                                          w=math.cos(0.25 * k))))  # fmt: skip
        b.write("/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tr]), k)
        rng = T["sensor_msgs/msg/Range"](header=b.header(1.0 + k, "alt"), radiation_type=1,
                                         field_of_view=0.1, min_range=0.1, max_range=1.5,
                                         range=[0.7, 2.0, float("inf")][k])  # fmt: skip
        b.write("/range", "sensor_msgs/msg/Range", rng, k)
        mag = T["sensor_msgs/msg/MagneticField"](header=b.header(1.0 + k, "imu"),
                                                 magnetic_field=b.vec((2e-5, 0.0, -4e-5)),
                                                 magnetic_field_covariance=np.zeros(9))  # fmt: skip
        b.write("/mag", "sensor_msgs/msg/MagneticField", mag, k)
    b.close()
    with BagReader(tmp_path / "s.bag") as bag:
        assert bag.topics["/tf"] == "tf2_msgs/msg/TFMessage"
        tf = read_tf(bag, "/tf")[("map", "base_link")]
        assert np.allclose(tf.planar, [[0, 0, 0], [1, 2, 0.5], [2, 4, 1.0]])
        r = read_range(bag, "/range")
        assert r.range_m[0] == pytest.approx(0.7) and np.isnan(r.range_m[1:]).all()
        assert not r.readings()[1].valid
        m = read_magnetic(bag, "/mag")
        assert np.allclose(m.field_ut, [[20.0, 0.0, -40.0]] * 3)


# ------------------------------------------------------------------------------ bad inputs
def _one_line_error(path: Path, needle: str, **kw) -> str:
    with pytest.raises(BadInputError) as ei:
        read_scan_log(path, **kw)
    msg = str(ei.value)
    assert "\n" not in msg and str(path) in msg and needle in msg, msg
    return msg


def test_bag_without_laser_scan_topic(tmp_path: Path) -> None:
    b = BagBuilder(tmp_path / "imu_only", "mcap")
    b.imu(1.0, 0.0)
    b.close()
    msg = _one_line_error(tmp_path / "imu_only", "no sensor_msgs/msg/LaserScan topic")
    assert "/imu [sensor_msgs/msg/Imu]" in msg


def test_topic_of_the_wrong_type(tmp_path: Path) -> None:
    b = BagBuilder(tmp_path / "w.bag", "bag1")
    stamps, poses = trajectory(2)
    b.scan("/scan", stamps[0], sensor_ranges(poses[0]), stamps[0])
    b.imu(1.0, 0.0)
    b.close()
    msg = _one_line_error(
        tmp_path / "w.bag", "topic /imu is sensor_msgs/msg/Imu", scan_topic="/imu"
    )
    assert "LaserScan" in msg
    _one_line_error(tmp_path / "w.bag", "no topic /nope", scan_topic="/nope")
    _one_line_error(tmp_path / "w.bag", "topic /scan is sensor_msgs/msg/LaserScan",
                    imu_topic="/scan")  # fmt: skip


def test_ambiguous_topics_list_the_candidates(tmp_path: Path) -> None:
    b = BagBuilder(tmp_path / "two", "sqlite3")
    stamps, poses = trajectory(3)
    for k in range(3):
        b.scan("/front/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
        b.scan("/rear/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
    b.close()
    msg = _one_line_error(tmp_path / "two", "2 LaserScan topics (/front/scan, /rear/scan)")
    assert "--scan-topic" in msg
    assert len(read_scan_log(tmp_path / "two", scan_topic="/rear/scan")) == 3


def test_the_slam_command_names_the_topic_and_takes_the_imu_when_asked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``quadnav slam`` on a bag with two LaserScan topics: the one-line error names
    --scan-topic, which picks one; laser only by default, the gyro with --imu (or
    --imu-topic); a bag's flags on a CARMEN log, or --imu on a bag without an IMU, exit 2."""
    n = 12
    stamps, poses = trajectory(n)
    b = BagBuilder(tmp_path / "two", "mcap")
    for k in range(n):
        b.scan("/front/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
        b.scan("/rear/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
    b.close()
    bag, out = str(tmp_path / "two"), tmp_path / "out"
    assert main(["slam", bag, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--scan-topic" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    assert main(["slam", bag, "--out", str(out), "--no-progress", "--imu",
                 "--scan-topic", "/rear/scan"]) == 2  # fmt: skip
    assert "--imu" in capsys.readouterr().err and not out.exists()
    assert main(["slam", bag, "--out", str(out), "--scan-topic", "/rear/scan",
                 "--no-progress"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scans"] == n and metrics["imu"] is False

    b = BagBuilder(tmp_path / "gyro", "mcap")
    for k in range(n):
        b.scan("/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
    for t in T0 + 0.01 * np.arange(10 * n - 9):
        b.imu(t, float(yaw_rate_of(t)))
    b.close()
    for flags in (["--imu"], ["--imu-topic", "/imu"]):
        out = tmp_path / f"gyro{len(flags)}"
        assert main(["slam", str(tmp_path / "gyro"), "--out", str(out), "--no-progress",
                     *flags]) == 0  # fmt: skip
        assert json.loads((out / "metrics.json").read_text())["imu"] is True
    carmen = tmp_path / "room.log"
    carmen.write_text("".join(f"FLASER 3 1 1 1 0 0 0 0 0 0 {k} host {k}\n" for k in range(3)))
    for flags in (["--imu"], ["--scan-topic", "/scan"], ["--odom-topic", "/odom"]):
        assert main(["slam", str(carmen), "--out", str(tmp_path / "c"), *flags]) == 2
        assert "only for a ROS bag" in capsys.readouterr().err
    assert main(["slam", bag, "--out", str(tmp_path / "o"), "--odom-topic", "/odom"]) == 2
    assert "--odometry" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["garbage.bag", "truncated.bag", "truncated_mcap", "no_meta"])
def test_corrupt_bags(tmp_path: Path, damage: str) -> None:
    stamps, poses = trajectory(20)
    kind = "bag1" if damage.endswith(".bag") else "mcap"
    good = _path(tmp_path, kind, "good")
    b = BagBuilder(good, kind)
    for k in range(20):
        b.scan("/scan", stamps[k], sensor_ranges(poses[k]), stamps[k])
    b.close()
    bad = tmp_path / damage
    if damage == "garbage.bag":
        bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    elif damage == "truncated.bag":
        bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    else:
        bad.mkdir()
        mcap = next(good.glob("*.mcap"))
        data = mcap.read_bytes()
        if damage == "truncated_mcap":
            (bad / "metadata.yaml").write_text(
                (good / "metadata.yaml").read_text().replace(mcap.name, "truncated_mcap.mcap")
            )
            (bad / "truncated_mcap.mcap").write_bytes(data[: len(data) // 2])
        else:
            (bad / "x.mcap").write_bytes(data)
    with pytest.raises(BadInputError) as ei:
        read_scan_log(bad)
    msg = str(ei.value)
    assert "\n" not in msg and str(bad) in msg, msg


def test_missing_path(tmp_path: Path) -> None:
    _one_line_error(tmp_path / "nothing.bag", "no such file")

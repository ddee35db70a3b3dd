"""ROS bags in and out, with the pure-Python ``rosbags`` library (no ROS installation needed).

In: rosbag1 ``.bag`` files and rosbag2 folders (sqlite3 or MCAP storage) are opened with
``rosbags.highlevel.AnyReader``, which takes the message definitions from the bag itself.
Topics are found by message type when not named; every message is placed by its header stamp,
not by the time the recorder received it, so out-of-order messages are sorted and duplicates
(the same header stamp twice on one topic) are dropped. The supported types and what they
become:

=================================  =====================================================
``sensor_msgs/msg/LaserScan``      :class:`nav.msgs.LaserScan` (via :class:`BagScanLog`)
``sensor_msgs/msg/Imu``            :class:`ImuSeries` (gyro, accel, orientation arrays)
``sensor_msgs/msg/MagneticField``  :class:`MagneticSeries` (field in uT)
``sensor_msgs/msg/Range``          :class:`RangeSeries`
``nav_msgs/msg/Odometry``          :class:`OdometrySeries` (planar and full pose)
``tf2_msgs/msg/TFMessage``         :class:`TransformSeries` per (parent, child) frame pair
=================================  =====================================================

:func:`read_scan_log` gathers what offline SLAM consumes from a bag, and :func:`run_bag_slam`
runs :class:`nav.slam.offline.SubmapSlam` on it with the scans' own beam geometry, the gyro
yaw rate integrated between scans as the rotation prior (when the bag has an IMU) and the
odometry increments as the motion prior (when asked).

Out: :class:`sim.bag_recorder.BagRecorder` writes a run as a rosbag2 folder in MCAP storage.

Every failure a user can cause (no such path, a corrupt bag, a missing or ambiguous topic, a
topic of the wrong type) raises :class:`maps.errors.BadInputError` with one line naming the bag.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from maps.errors import BadInputError
from nav.angles import yaw_from_quaternion
from nav.msgs import CompassReading, ImuSample, LaserScan, RangeReading

if TYPE_CHECKING:
    from nav.slam.offline import MotionPrior, SubmapSlam

LASER_SCAN = "sensor_msgs/msg/LaserScan"
IMU = "sensor_msgs/msg/Imu"
MAGNETIC_FIELD = "sensor_msgs/msg/MagneticField"
RANGE = "sensor_msgs/msg/Range"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")  # ROS 1's older tf used the second

_SHORT = {
    LASER_SCAN: "LaserScan",
    IMU: "Imu",
    MAGNETIC_FIELD: "MagneticField",
    RANGE: "Range",
    ODOMETRY: "Odometry",
    TF_MESSAGE: "TFMessage",
}
_FLAG = {LASER_SCAN: "--scan-topic", IMU: "--imu-topic", ODOMETRY: "--odom-topic"}
TESLA_TO_UT = 1e6  # [uT/T] sensor_msgs/MagneticField is in tesla, nav.msgs in microtesla


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# ---------------------------------------------------------------------------------- opening
def is_bag(path: str | os.PathLike) -> bool:
    """True when ``path`` looks like a ROS bag: a ``.bag`` file, a rosbag2 folder (holding a
    ``metadata.yaml``, or a ``.mcap``/``.db3`` file), or a single ``.mcap``/``.db3`` file."""
    p = Path(path)
    if p.suffix in (".bag", ".mcap", ".db3"):
        return True
    if p.is_dir():
        return (p / "metadata.yaml").is_file() or any(
            c.suffix in (".mcap", ".db3") for c in p.iterdir()
        )
    return False


def _bag_location(path: str | os.PathLike) -> Path:
    """The path AnyReader opens: the ``.bag`` file, or the rosbag2 folder."""
    p = Path(path)
    if not p.exists():
        raise BadInputError(str(p), "no such file or folder; pass a .bag file or a rosbag2 folder")
    if p.is_file() and p.suffix in (".mcap", ".db3"):
        # a storage file inside its rosbag2 folder: open the folder
        if (p.parent / "metadata.yaml").is_file():
            return p.parent
        raise BadInputError(
            str(p), "a rosbag2 storage file needs its folder with metadata.yaml; pass the folder"
        )
    if p.is_file() and p.suffix != ".bag":
        raise BadInputError(str(p), "not a ROS bag: expected a .bag file or a rosbag2 folder")
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise BadInputError(str(p), "rosbag2 folder without metadata.yaml")
    return p


class BagReader:
    """An open bag: topics by name and type, decoded messages in header-stamp order.

    Use as a context manager::

        with BagReader("run.bag") as bag:
            topic = bag.choose_topic(LASER_SCAN)
            for stamp, msg in bag.messages(topic): ...

    Parameters
    ----------
    path
        A rosbag1 ``.bag`` file or a rosbag2 folder (sqlite3 or MCAP storage).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = str(path)
        self._location = _bag_location(path)
        self._reader: Any = None
        self.n_out_of_order: dict[str, int] = {}  # topic -> messages whose header stamp was
        # older than a message received before them
        self.n_duplicates: dict[str, int] = {}  # topic -> messages dropped as repeats

    def __enter__(self) -> BagReader:
        from rosbags.highlevel import AnyReader

        try:
            self._reader = AnyReader([self._location])
            self._reader.open()
        except Exception as exc:  # rosbags raises many kinds on a corrupt bag
            self._reader = None
            raise BadInputError(self.path, f"cannot read the bag ({_one_line(exc)})") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001 - closing a broken bag must not mask the error
                pass
            self._reader = None

    # ------------------------------------------------------------------ topics
    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> message type (ROS 2 spelling, ``pkg/msg/Type``) of every topic."""
        return {c.topic: c.msgtype for c in self._reader.connections}

    def message_count(self, topic: str) -> int:
        """Number of messages recorded on ``topic``."""
        return sum(c.msgcount for c in self._reader.connections if c.topic == topic)

    def choose_topic(
        self, msgtype: str, name: str | None = None, required: bool = True
    ) -> str | None:
        """The topic to read messages of ``msgtype`` from.

        Parameters
        ----------
        msgtype
            Wanted type, e.g. :data:`LASER_SCAN`.
        name
            The topic the user named (checked to exist and to carry ``msgtype``), or None to
            find the one topic of that type.
        required
            Raise when no topic of the type exists (else return None).

        Raises
        ------
        BadInputError
            The named topic is missing or of another type; no topic of the type exists (when
            required); several topics of the type exist and none was named (the message lists
            the candidates and the flag that picks one).
        """
        topics = self.topics
        short = _SHORT.get(msgtype, msgtype)
        flag = _FLAG.get(msgtype, "the topic option")
        if name is not None:
            if name not in topics:
                have = ", ".join(sorted(topics)) or "none"
                raise BadInputError(self.path, f"no topic {name} in the bag (topics: {have})")
            if topics[name] != msgtype:
                raise BadInputError(
                    self.path,
                    f"topic {name} is {topics[name]}, not {msgtype}; pass a {short} topic",
                )
            return name
        cands = sorted(t for t, ty in topics.items() if ty == msgtype)
        if len(cands) > 1:
            raise BadInputError(
                self.path,
                f"{len(cands)} {short} topics ({', '.join(cands)}); choose one with {flag}",
            )
        if not cands:
            if required:
                have = ", ".join(f"{t} [{ty}]" for t, ty in sorted(topics.items())) or "none"
                raise BadInputError(self.path, f"no {msgtype} topic in the bag (topics: {have})")
            return None
        return cands[0]

    # ------------------------------------------------------------------ messages
    def messages(self, topic: str) -> list[tuple[float, Any]]:
        """Every message on ``topic`` as ``(stamp [s], decoded message)``, sorted by stamp.

        The stamp is the header stamp (the first transform's for a TFMessage); a topic whose
        header stamps are all zero (never filled in) falls back to the receive times. Ties keep
        the receive order; a message with the same stamp as the one before it is a duplicate
        and dropped (TFMessage: only when it also carries the same frames).
        """
        conns = [c for c in self._reader.connections if c.topic == topic]
        raw: list[tuple[float, float, Any]] = []
        try:
            for conn, t_rx, data in self._reader.messages(connections=conns):
                msg = self._reader.deserialize(data, conn.msgtype)
                raw.append((_header_stamp(msg), t_rx * 1e-9, msg))
        except Exception as exc:  # truncated chunk, bad CDR, ...
            raise BadInputError(
                self.path, f"cannot decode {topic} ({_one_line(exc)}); is the bag corrupt?"
            ) from None
        if raw and all(h == 0.0 for h, _, _ in raw):
            raw = [(rx, rx, m) for _, rx, m in raw]
        header = np.array([h for h, _, _ in raw])
        order = np.argsort(header, kind="stable")
        self.n_out_of_order[topic] = int(np.sum(np.diff(header) < 0)) if header.size else 0
        out: list[tuple[float, Any]] = []
        dups = 0
        for i in order:
            h, _, m = raw[i]
            if out and h == out[-1][0] and _same_frames(out[-1][1], m):
                dups += 1
                continue
            out.append((float(h), m))
        self.n_duplicates[topic] = dups
        return out


def _stamp_s(t: Any) -> float:
    return float(t.sec) + 1e-9 * float(t.nanosec)


def _header_stamp(msg: Any) -> float:
    if hasattr(msg, "header"):
        return _stamp_s(msg.header.stamp)
    if hasattr(msg, "transforms") and msg.transforms:
        return _stamp_s(msg.transforms[0].header.stamp)
    return 0.0


def _same_frames(a: Any, b: Any) -> bool:
    """Two messages with equal stamps are duplicates unless they are TFMessages of other
    frames (a tf publisher sends several frames at one stamp)."""
    if hasattr(a, "transforms"):
        fa = [(t.header.frame_id, t.child_frame_id) for t in a.transforms]
        fb = [(t.header.frame_id, t.child_frame_id) for t in b.transforms]
        return fa == fb
    return True


# ---------------------------------------------------------------------------------- series
@dataclass
class ImuSeries:
    """IMU messages of one topic, in stamp order, in the IMU's frame (``frame_id``)."""

    stamps: np.ndarray  # (N,) [s]
    gyro: np.ndarray  # (N, 3) angular velocity [rad/s]
    accel: np.ndarray  # (N, 3) linear acceleration (specific force) [m/s^2]
    orientation: np.ndarray  # (N, 4) [x, y, z, w]; nan rows where the bag has none
    frame_id: str = ""

    def samples(self) -> list[ImuSample]:
        """The messages as :class:`nav.msgs.ImuSample` (IMU frame taken as the body frame)."""
        return [
            ImuSample(float(t), g.copy(), a.copy())
            for t, g, a in zip(self.stamps, self.gyro, self.accel, strict=True)
        ]

    def yaw_at(self, stamps: np.ndarray) -> np.ndarray:
        """(S,) gyro z rate integrated (trapezoid) up to each of ``stamps`` (S,) [s], from the
        first sample [rad]; nan for stamps outside the IMU's time span."""
        if self.stamps.size < 2:
            return np.full(np.shape(stamps), np.nan)
        wz = self.gyro[:, 2]
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (wz[1:] + wz[:-1]) * np.diff(self.stamps))])
        yaw = np.interp(stamps, self.stamps, cum)
        outside = (stamps < self.stamps[0]) | (stamps > self.stamps[-1])
        return np.where(outside, np.nan, yaw)


@dataclass
class MagneticSeries:
    """MagneticField messages of one topic, in stamp order."""

    stamps: np.ndarray  # (N,) [s]
    field_ut: np.ndarray  # (N, 3) flux density in the sensor frame [uT]
    frame_id: str = ""

    def readings(self) -> list[CompassReading]:
        """The messages as :class:`nav.msgs.CompassReading`."""
        return [
            CompassReading(float(t), f.copy())
            for t, f in zip(self.stamps, self.field_ut, strict=True)
        ]


@dataclass
class RangeSeries:
    """Range messages of one topic, in stamp order."""

    stamps: np.ndarray  # (N,) [s]
    range_m: np.ndarray  # (N,) [m]; nan where outside [min, max] or not finite
    min_range_m: np.ndarray  # (N,) [m]
    max_range_m: np.ndarray  # (N,) [m]
    frame_id: str = ""

    def readings(self) -> list[RangeReading]:
        """The messages as :class:`nav.msgs.RangeReading`."""
        return [
            RangeReading(float(t), float(r), float(lo), float(hi))
            for t, r, lo, hi in zip(
                self.stamps, self.range_m, self.min_range_m, self.max_range_m, strict=True
            )
        ]


@dataclass
class OdometrySeries:
    """Odometry messages of one topic, in stamp order."""

    stamps: np.ndarray  # (N,) [s]
    position: np.ndarray  # (N, 3) in header.frame_id [m]
    quaternion: np.ndarray  # (N, 4) [x, y, z, w]
    pose_covariance: np.ndarray  # (N, 6, 6) x y z rot_x rot_y rot_z [m^2, rad^2]
    frame_id: str = ""
    child_frame_id: str = ""

    @property
    def planar(self) -> np.ndarray:
        """(N, 3) x [m], y [m], yaw [rad]."""
        return np.column_stack([self.position[:, :2], yaw_from_quaternion(self.quaternion)])


@dataclass
class TransformSeries:
    """The transforms of one (parent, child) frame pair, in stamp order."""

    parent: str
    child: str
    stamps: np.ndarray  # (N,) [s]
    translation: np.ndarray  # (N, 3) child origin in parent [m]
    quaternion: np.ndarray  # (N, 4) parent_from_child [x, y, z, w]

    @property
    def planar(self) -> np.ndarray:
        """(N, 3) x [m], y [m], yaw [rad]."""
        return np.column_stack([self.translation[:, :2], yaw_from_quaternion(self.quaternion)])


def _vec3(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _quat(q: Any) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def read_imu(bag: BagReader, topic: str) -> ImuSeries:
    """The IMU messages of ``topic`` (orientation nan where ``orientation_covariance[0]`` is
    -1, REP 145's "no orientation")."""
    msgs = bag.messages(topic)
    n = len(msgs)
    gyro, accel, quat = np.zeros((n, 3)), np.zeros((n, 3)), np.full((n, 4), np.nan)
    for i, (_, m) in enumerate(msgs):
        gyro[i] = _vec3(m.angular_velocity)
        accel[i] = _vec3(m.linear_acceleration)
        if float(m.orientation_covariance[0]) != -1.0:
            quat[i] = _quat(m.orientation)
    frame = msgs[0][1].header.frame_id if msgs else ""
    return ImuSeries(np.array([s for s, _ in msgs]), gyro, accel, quat, frame)


def read_magnetic(bag: BagReader, topic: str) -> MagneticSeries:
    """The MagneticField messages of ``topic`` (tesla converted to microtesla)."""
    msgs = bag.messages(topic)
    f = np.array([_vec3(m.magnetic_field) for _, m in msgs], dtype=float).reshape(-1, 3)
    frame = msgs[0][1].header.frame_id if msgs else ""
    return MagneticSeries(np.array([s for s, _ in msgs]), f * TESLA_TO_UT, frame)


def read_range(bag: BagReader, topic: str) -> RangeSeries:
    """The Range messages of ``topic``; a range outside [min_range, max_range] (or +-inf, REP
    117's too far / too close) becomes nan."""
    msgs = bag.messages(topic)
    r = np.array([float(m.range) for _, m in msgs])
    lo = np.array([float(m.min_range) for _, m in msgs])
    hi = np.array([float(m.max_range) for _, m in msgs])
    with np.errstate(invalid="ignore"):
        r = np.where(np.isfinite(r) & (r >= lo) & (r <= hi), r, np.nan)
    frame = msgs[0][1].header.frame_id if msgs else ""
    return RangeSeries(np.array([s for s, _ in msgs]), r, lo, hi, frame)


def read_odometry(bag: BagReader, topic: str) -> OdometrySeries:
    """The Odometry messages of ``topic`` (pose and its covariance)."""
    msgs = bag.messages(topic)
    n = len(msgs)
    pos, quat, cov = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 6, 6))
    for i, (_, m) in enumerate(msgs):
        pos[i] = _vec3(m.pose.pose.position)
        quat[i] = _quat(m.pose.pose.orientation)
        cov[i] = np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
    frame = (msgs[0][1].header.frame_id, msgs[0][1].child_frame_id) if msgs else ("", "")
    return OdometrySeries(np.array([s for s, _ in msgs]), pos, quat, cov, *frame)


def read_tf(bag: BagReader, topic: str) -> dict[tuple[str, str], TransformSeries]:
    """Every transform on a TFMessage ``topic`` (``/tf`` or ``/tf_static``), per (parent,
    child) pair, sorted by each transform's own header stamp, duplicates dropped."""
    rows: dict[tuple[str, str], list[tuple[float, tuple, tuple]]] = {}
    for _, m in bag.messages(topic):
        for tr in m.transforms:
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            t = tr.transform
            rows.setdefault(key, []).append(
                (_stamp_s(tr.header.stamp), _vec3(t.translation), _quat(t.rotation))
            )
    out: dict[tuple[str, str], TransformSeries] = {}
    for key, r in rows.items():
        st = np.array([x[0] for x in r])
        order = np.argsort(st, kind="stable")
        keep = np.ones(order.size, dtype=bool)
        keep[1:] = np.diff(st[order]) != 0
        idx = order[keep]
        out[key] = TransformSeries(
            key[0],
            key[1],
            st[idx],
            np.array([r[i][1] for i in idx]).reshape(-1, 3),
            np.array([r[i][2] for i in idx]).reshape(-1, 4),
        )
    return out


def _laser_scan(stamp: float, m: Any) -> tuple[LaserScan, np.ndarray]:
    """A LaserScan message as a nav.msgs.LaserScan (nan = no return) and the raw ranges with
    the no-return / invalid distinction kept (+inf no return, nan invalid).

    REP 117: +inf is "nothing within range_max", -inf "too close", nan "erroneous"; ROS also
    says ranges outside [range_min, range_max] are to be discarded. Here a return above
    range_max (or +inf) is a no-return beam (free space along it), one below range_min
    (or -inf, nan) is invalid (no information).
    """
    r = np.asarray(m.ranges, dtype=np.float64)
    lo, hi = float(m.range_min), float(m.range_max)
    with np.errstate(invalid="ignore"):
        no_ret = (r == np.inf) | (r > hi)
        invalid = ~no_ret & (~np.isfinite(r) | (r < lo))
    kept = np.where(no_ret, np.inf, np.where(invalid, np.nan, r)).astype(np.float32)
    nav_ranges = np.where(no_ret | invalid, np.nan, r)
    scan = LaserScan(
        stamp=stamp,
        angle_min=float(m.angle_min),
        angle_increment=float(m.angle_increment),
        range_min=lo,
        range_max=hi,
        ranges=nav_ranges,
    )
    return scan, kept


# ---------------------------------------------------------------------------------- scan log
@dataclass
class BagScanLog:
    """What offline SLAM consumes from a bag: scans, and optional IMU, odometry and reference.

    The fields ``path, stamps, ranges, poses, odom_poses, odom`` and the methods ``__len__``,
    ``scan``, ``has_reference`` and ``has_odometry`` are those of
    :class:`nav.slam.carmen.CarmenLog`, so ``quadnav slam`` treats both alike; the beam geometry
    of each scan (its own angle_min, angle_increment, range_min, range_max) is kept.
    """

    path: str
    scan_topic: str
    stamps: np.ndarray  # (S,) header stamps of the scans [s], increasing
    ranges: list[np.ndarray]  # S arrays (n_k,) [m]: +inf no return, nan invalid
    angle_min: np.ndarray  # (S,) [rad]
    angle_increment: np.ndarray  # (S,) [rad]
    range_min: np.ndarray  # (S,) [m]
    range_max: np.ndarray  # (S,) [m]
    frame_id: str = ""  # the scans' frame
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # (S, 3) reference pose at each scan (x [m], y [m], yaw [rad]) from a ground-truth tf
    # (map -> base_link_truth), zeros when the bag has none
    odom_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # (S, 3) odometry pose interpolated at each scan [m, m, rad], zeros without odometry
    odom: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    # (M, 4) odometry messages: t [s], x [m], y [m], yaw [rad]
    imu_yaw: np.ndarray | None = None  # (S,) integrated gyro yaw at each scan [rad] (nan
    # outside the IMU's span), None without an IMU topic
    imu_topic: str | None = None
    odom_topic: str | None = None
    reference_frames: tuple[str, str] | None = None  # (parent, child) of the reference tf
    n_out_of_order: int = 0  # scans received after a scan with a later header stamp
    n_duplicates: int = 0  # scans dropped as repeats of the same stamp

    def __post_init__(self) -> None:
        s = len(self.ranges)
        if self.poses.shape[0] != s:
            self.poses = np.zeros((s, 3))
        if self.odom_poses.shape[0] != s:
            self.odom_poses = np.zeros((s, 3))

    def __len__(self) -> int:
        return len(self.ranges)

    def angles(self, k: int) -> np.ndarray:
        """(n_k,) beam angles of scan k in its frame [rad]."""
        n = self.ranges[k].shape[0]
        return float(self.angle_min[k]) + float(self.angle_increment[k]) * np.arange(n)

    def scan(self, k: int) -> LaserScan:
        """Scan k as a :class:`nav.msgs.LaserScan` (nan = no return or invalid)."""
        r = self.ranges[k].astype(float)
        return LaserScan(
            stamp=float(self.stamps[k]),
            angle_min=float(self.angle_min[k]),
            angle_increment=float(self.angle_increment[k]),
            range_min=float(self.range_min[k]),
            range_max=float(self.range_max[k]),
            ranges=np.where(np.isfinite(r), r, np.nan),
        )

    def has_reference(self) -> bool:
        """True when the bag carries a reference trajectory (a ground-truth tf)."""
        return self.reference_frames is not None

    def has_odometry(self) -> bool:
        """True when odometry was read and carries motion."""
        return bool(self.odom.shape[0] and np.abs(self.odom[:, 1:]).sum() > 0)

    def has_imu(self) -> bool:
        """True when an IMU topic was read and covers at least two scans."""
        return self.imu_yaw is not None and int(np.isfinite(self.imu_yaw).sum()) >= 2


def _interp_planar(t: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(S, 3) planar poses (N, 3) at stamps ``t`` (N,) interpolated at ``at`` (S,) (yaw
    unwrapped first; clamped at the ends)."""
    yaw = np.unwrap(poses[:, 2])
    x = np.interp(at, t, poses[:, 0])
    y = np.interp(at, t, poses[:, 1])
    th = np.interp(at, t, yaw)
    return np.column_stack([x, y, np.arctan2(np.sin(th), np.cos(th))])


def read_scan_log(
    path: str | os.PathLike,
    scan_topic: str | None = None,
    imu_topic: str | None = None,
    odom_topic: str | None = None,
    use_odometry: bool = False,
    use_imu: bool = True,
    reference: tuple[str, str] = ("map", "base_link_truth"),
) -> BagScanLog:
    """Read the scans (and IMU, odometry, reference) of a bag for offline SLAM.

    Parameters
    ----------
    path
        A rosbag1 ``.bag`` file or a rosbag2 folder (sqlite3 or MCAP).
    scan_topic, imu_topic, odom_topic
        Topics to use; None finds the one topic of the type (ambiguity is an error).
    use_odometry
        Read odometry (an Odometry topic is then required); otherwise odometry is ignored.
    use_imu
        Read the IMU when the bag has one (a named ``imu_topic`` is always read).
    reference
        (parent, child) frames of a ground-truth tf used as the reference trajectory when the
        bag's ``/tf`` carries it (quadnav's bags do).

    Raises
    ------
    BadInputError
        Unreadable or corrupt bag, no LaserScan topic, an ambiguous or wrong-typed topic,
        ``use_odometry`` without an Odometry topic, or a scan topic without any scan.
    """
    with BagReader(path) as bag:
        st = bag.choose_topic(LASER_SCAN, scan_topic)
        assert st is not None
        msgs = bag.messages(st)
        if not msgs:
            raise BadInputError(str(path), f"topic {st} has no messages")
        stamps = np.array([s for s, _ in msgs])
        ranges, amin, ainc, rmin, rmax = [], [], [], [], []
        for s, m in msgs:
            scan, kept = _laser_scan(s, m)
            if not (math.isfinite(scan.angle_increment) and math.isfinite(scan.angle_min)):
                raise BadInputError(str(path), f"{st}: non-finite angle_min/angle_increment")
            ranges.append(kept)
            amin.append(scan.angle_min)
            ainc.append(scan.angle_increment)
            rmin.append(scan.range_min)
            rmax.append(scan.range_max)
        log = BagScanLog(
            path=str(path),
            scan_topic=st,
            stamps=stamps,
            ranges=ranges,
            angle_min=np.array(amin),
            angle_increment=np.array(ainc),
            range_min=np.array(rmin),
            range_max=np.array(rmax),
            frame_id=msgs[0][1].header.frame_id,
            n_out_of_order=bag.n_out_of_order[st],
            n_duplicates=bag.n_duplicates[st],
        )
        # IMU: the gyro's yaw rate, integrated, is the rotation prior between scans
        it = bag.choose_topic(IMU, imu_topic, required=False) if (use_imu or imu_topic) else None
        if it is not None:
            imu = read_imu(bag, it)
            log.imu_topic = it
            log.imu_yaw = imu.yaw_at(stamps)
        # odometry only when asked
        if use_odometry:
            ot = bag.choose_topic(ODOMETRY, odom_topic, required=False)
            if ot is None:
                raise BadInputError(
                    str(path), "--odometry: the bag has no nav_msgs/msg/Odometry topic"
                )
            od = read_odometry(bag, ot)
            if od.stamps.size:
                log.odom_topic = ot
                log.odom = np.column_stack([od.stamps, od.planar])
                log.odom_poses = _interp_planar(od.stamps, od.planar, stamps)
        elif odom_topic is not None:
            bag.choose_topic(ODOMETRY, odom_topic)  # a named topic is still checked
        # reference trajectory from a ground-truth tf, when present
        tf_topics = [t for t, ty in bag.topics.items() if ty in TF_TYPES and t != "/tf_static"]
        for t in tf_topics:
            series = read_tf(bag, t).get(reference)
            if series is not None and series.stamps.size >= 2:
                log.poses = _interp_planar(series.stamps, series.planar, stamps)
                log.reference_frames = reference
                break
    return log


# ---------------------------------------------------------------------------------- SLAM
def scan_points_kinds(
    ranges: np.ndarray, angles: np.ndarray, max_range_m: float, range_max_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) [m] in the scan frame and beam kinds (n,) of a bag scan.

    ``ranges`` (n,) [m] use :class:`BagScanLog`'s convention (+inf no return, nan invalid).
    A return beyond the SLAM's ``max_range_m`` is treated as no return; a no-return beam's
    point lies at ``min(max_range_m, range_max_m)`` (the sensor saw free space that far).
    """
    from nav.slam.mapper import INVALID, NO_RETURN, WALL

    r = np.asarray(ranges, dtype=float)
    kinds = np.full(r.shape, WALL, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        no_ret = (r == np.inf) | (r >= max_range_m)
    invalid = np.isnan(r)
    kinds[no_ret] = NO_RETURN
    kinds[invalid] = INVALID
    rr = np.where(no_ret, min(max_range_m, range_max_m), np.where(invalid, 0.0, r))
    return np.stack([rr * np.cos(angles), rr * np.sin(angles)], axis=1), kinds


def run_bag_slam(
    log: BagScanLog,
    config: Any = None,
    use_odometry: bool = False,
    use_imu: bool = False,
    progress: Any = None,
) -> Any:
    """Offline submap SLAM on a bag's scans; the output frame is the first scan's pose.

    The motion prior of scan k, in the frame of scan k-1:

    - odometry (``use_odometry`` and the log has it): the odometry increment
      ``relative_pose(odom_{k-1}, odom_k)``;
    - IMU (``use_imu`` and the IMU covers both stamps): translation from constant velocity,
      ``(dt_k / dt_{k-1}) * t(relative_pose(p_{k-2}, p_{k-1}))``, rotation from the gyro,
      ``dyaw = int_{t_{k-1}}^{t_k} omega_z dt`` (IMU frame taken as aligned with the scan
      frame about z); where it does not, the SLAM's own prior (constant velocity);
    - neither (laser only): none, and the tracked front end decides each scan's pose a few
      scans late, as on a laser-only CARMEN log (``nav.slam.offline.slam_scans``).

    Parameters
    ----------
    log
        From :func:`read_scan_log`.
    config
        :class:`nav.slam.offline.SlamConfig` (default settings when None).
    progress
        Optional tqdm-like object with ``update(n)``.

    Returns
    -------
    :class:`nav.slam.offline.SlamResult`
    """
    from nav.slam.offline import SlamConfig, beam_angles, odometry_prior, slam_scans

    cfg = config or SlamConfig()
    angles = beam_angles(log)

    def scan(k: int) -> tuple[np.ndarray, np.ndarray]:
        return scan_points_kinds(log.ranges[k], angles(k), cfg.max_range_m, log.range_max[k])

    motion = None
    if use_odometry and log.has_odometry():
        motion = odometry_prior(log.odom_poses)
    elif use_imu and log.imu_yaw is not None and log.has_imu():
        motion = _gyro_prior(log.stamps, log.imu_yaw)
    return slam_scans(log.stamps, scan, cfg, motion, progress)


def _gyro_prior(stamps: np.ndarray, yaw: np.ndarray) -> MotionPrior:
    """The IMU's motion prior (:func:`run_bag_slam`) from the scan stamps (S,) [s] and the
    integrated gyro yaw (S,) [rad] at them (nan where the IMU does not cover a stamp: then
    the SLAM's own prior)."""
    from nav.slam.posegraph import relative_pose

    def motion(k: int, slam: SubmapSlam) -> np.ndarray | None:
        if not (np.isfinite(yaw[k]) and np.isfinite(yaw[k - 1])):
            return None
        trans = np.zeros(2)
        if k > 1 and len(slam.local) >= 2:
            dt_prev = float(stamps[k - 1] - stamps[k - 2])
            scale = float(stamps[k] - stamps[k - 1]) / dt_prev if dt_prev > 0 else 1.0
            trans = scale * relative_pose(slam.local[-2], slam.local[-1])[:2]
        return np.array([trans[0], trans[1], float(yaw[k] - yaw[k - 1])])

    return motion

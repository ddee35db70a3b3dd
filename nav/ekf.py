"""The error-state EKF of the flight software: IMU-driven, compass, IR altimeter, scan-match pose.

Data are pushed in (``add_imu``, ``add_compass``, ``add_range``, ``add_pose``) and results pulled
out (``estimate()``, ``health``). The math lives in :mod:`nav.ekf_models`; this module adds the
stateful parts: start-up at rest, chi-square innovation gating with per-sensor counters and
health, and delayed fusion of late measurements by state history and replay.

Late measurements (docs/ekf.md): every IMU step stores ``(stamp, x, P, imu)`` and the
measurements fused after it in a ring buffer covering ``history_s``. A measurement whose stamp
lies before the newest IMU stamp is fused at the buffered step nearest its stamp (after the
measurements with stamps up to its own), and the filter is re-predicted through the buffered
IMU samples, re-fusing the buffered measurements on the way. The result equals fusing it on
time, up to the IMU-period quantisation of stamps. Measurements older than the buffer, or not
newer than the last one of the same sensor, are rejected and counted.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import update as kf_update
from scipy.stats import chi2

from nav import ekf_models as em
from nav.angles import wrap_angle, yaw_from_quaternion
from nav.msgs import CompassReading, ImuSample, PoseMeasurement, RangeReading, StateEstimate

SENSORS = ("compass", "altimeter", "pose")  # aiding sensors with health flags
# every update kind, with counters ("rest": on the ground; "drag": the accelerometer's rotor
# drag reading in flight)
_UPDATES = SENSORS + ("rest", "drag")

_DEG = math.pi / 180.0
_UG = 9.80665e-6  # one micro-g [m/s^2]


@dataclass(frozen=True, slots=True)
class EkfConfig:
    """Noise models, gating and health thresholds of :class:`ErrorStateEkf`.

    Defaults describe a cheap MEMS IMU (MPU-6000 class), a 3-axis magnetometer, a Sharp-type
    IR altimeter and a 2D scan matcher; the simulator's sensor models should use the same values.
    """

    # IMU (continuous-time densities)
    gyro_noise_density: float = 0.005 * _DEG  # [rad/s/sqrt(Hz)] gyro white noise
    accel_noise_density: float = 400.0 * _UG  # [m/s^2/sqrt(Hz)] accelerometer white noise
    gyro_bias_random_walk: float = 2.0e-5  # [rad/s^2/sqrt(Hz)] gyro bias drift density
    accel_bias_random_walk: float = 2.0e-4  # [m/s^3/sqrt(Hz)] accel bias drift density
    gravity: float = 9.81  # [m/s^2] magnitude; W z is up
    # compass
    declination: float = 0.0  # [rad] map north (W +y) to magnetic north, positive east (+x)
    compass_field_std: float = 0.3  # [uT] per-axis magnetometer noise
    compass_heading_std: float = 0.01  # [rad] heading noise floor (iron, disturbances)
    compass_min_horizontal_field: float = 5.0  # [uT] weaker horizontal field: not fused
    # IR altimeter
    floor_z: float = 0.0  # [m] floor plane height in W (maps.environment.Environment)
    altimeter_std: float = 0.02  # [m] range noise
    altimeter_max_tilt: float = 30.0 * _DEG  # [rad] no fusion beyond this estimated tilt
    # gating and health
    gate_probability: float = 0.997  # [-] chi-square acceptance probability per update
    max_consecutive_rejections: int = 10  # [-] more rejections in a row: sensor unhealthy
    inflate_after_rejections: int = 3  # [-] this many rejections in a row: fading memory (0: off)
    inflation_factor: float = 4.0  # [-] P is multiplied by this at each further rejection
    max_inflation: float = 256.0  # [-] ... up to this in all per run of rejections (std x16)
    inflate_sensors: tuple[str, ...] = ("pose",)  # sensors trusted over a diverging prediction
    compass_timeout: float = 1.0  # [s] no usable compass reading for this long: unhealthy
    altimeter_timeout: float = 1.0  # [s] same for the altimeter (out of range counts as usable)
    pose_timeout: float = 1.0  # [s] same for scan-match poses
    required_sensors: tuple[str, ...] = SENSORS  # sensors whose health the overall flag needs
    # [m] larger horizontal position std: unhealthy. 1 m since the consider update below:
    # with it the std along a rack aisle grows honestly, and at 0.5 m one of four whole
    # warehouse explores landed in an aisle, its error there 27-37 cm (docs/ekf.md)
    max_horizontal_std: float = 1.0
    # a pose measurement's horizontal direction with a std above this (a scan matched along
    # a corridor or a rack aisle) is a consider direction: the update moves neither the
    # position nor the velocity along it (0: off; see _consider_gain)
    pose_consider_std: float = 1.0  # [m]
    # rotor drag in flight (0: not fused): the accelerometer's body x/y reading is -mu v_B
    drag_per_mass: tuple[float, float] = (0.0, 0.0)  # [1/s] mu = k/m along x_B, y_B
    drag_window_s: float = 0.05  # [s] readings averaged into one update
    drag_model_std: float = 0.02  # [m/s^2] model error of the mean (non-linear drag, lag)
    drag_coefficient_rel_std: float = 0.1  # [-] relative error of mu (adds mu |v_B| times it)
    drag_min_height: float = 0.3  # [m] body origin above the floor: airborne
    # on the ground (after landing)
    rest_velocity_std: float = 0.02  # [m/s] zero-velocity pseudo-measurement
    rest_height_std: float = 0.01  # [m] resting height pseudo-measurement
    # delayed fusion
    history_s: float = 0.5  # [s] how far back a late measurement may be fused
    # start-up
    init_position_std: float = 0.02  # [m] std of the position given to initialize_at_rest
    init_velocity_std: float = 0.01  # [m/s] std of the (zero) velocity at rest
    init_gyro_bias_std: float = 2.0e-4  # [rad/s] floor on the at-rest gyro bias std
    init_accel_bias_std: float = 0.05  # [m/s^2] prior std of the accel bias

    def __post_init__(self) -> None:
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must lie in (0, 1)")
        unknown = set(self.required_sensors) - set(SENSORS)
        if unknown:
            raise ValueError(f"required_sensors: unknown sensors {sorted(unknown)}")


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """Counters and health of one aiding sensor (a snapshot)."""

    accepted: int  # [-] updates that passed the gate and were fused
    rejected: int  # [-] updates that failed the chi-square gate
    skipped: int  # [-] readings not fusable (altimeter out of range / tilted, weak field)
    too_old: int  # [-] late beyond the history buffer
    out_of_order: int  # [-] stamp not newer than the sensor's previous reading
    consecutive_rejections: int  # [-] gate failures since the last accepted update
    last_accepted_stamp: float  # [s] nan before the first accepted update
    last_nis: float  # [-] NIS of the latest gated update (nan before any)
    healthy: bool


@dataclass(frozen=True, slots=True)
class EkfHealth:
    """Health of the estimator as missions and the viewer read it."""

    stamp: float  # [s] filter time
    compass: SensorHealth
    altimeter: SensorHealth
    pose: SensorHealth
    healthy: bool  # required sensors healthy, state finite, horizontal std bounded


@dataclass(frozen=True, slots=True)
class UpdateDiagnostics:
    """The math of one gated update (filterpy names)."""

    stamp: float  # [s] measurement stamp
    sensor: str
    y: np.ndarray  # (m,) innovation
    S: np.ndarray  # (m, m) innovation covariance
    K: np.ndarray  # (15, m) Kalman gain (zeros when rejected)
    nis: float  # [-] y^T S^-1 y
    threshold: float  # [-] chi-square gate for m dof
    accepted: bool
    late: bool  # fused at a past stamp by replay


class _SensorCounters:
    __slots__ = (
        "accepted",
        "rejected",
        "skipped",
        "too_old",
        "out_of_order",
        "consecutive",
        "last_accepted",
        "last_usable",
        "last_stamp",
        "last_nis",
    )

    def __init__(self, t0: float) -> None:
        self.accepted = 0
        self.rejected = 0
        self.skipped = 0
        self.too_old = 0
        self.out_of_order = 0
        self.consecutive = 0
        self.last_accepted = math.nan
        self.last_usable = t0  # accepted or legitimately skipped
        self.last_stamp = -math.inf
        self.last_nis = math.nan

    def skip(self, stamp: float, usable: bool) -> None:
        """A message at ``stamp`` [s] not fused; ``usable``: the sensor works and legitimately
        had nothing to say (it counts for the timeout)."""
        self.skipped += 1
        if usable:
            self.last_usable = max(self.last_usable, float(stamp))


@dataclass(slots=True)
class _Step:
    """One buffered IMU step: the state right after predicting to ``stamp``, then the events."""

    stamp: float
    x: np.ndarray
    P: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    events: list[tuple[float, str, object]] = field(default_factory=list)


_NO_DIRECTIONS = np.zeros((2, 0))  # (2, 0): a measurement blind to no horizontal direction


def _weak_directions(R: np.ndarray, consider_std: float) -> np.ndarray:
    """(2, k) the unit horizontal directions, as columns, in which the (3, 3) noise ``R`` of
    a pose measurement has a std above ``consider_std`` [m] (k = 0, 1 or 2; none when
    ``consider_std`` is 0): where a scan matched along a corridor or a rack aisle is blind."""
    if consider_std <= 0.0:
        return _NO_DIRECTIONS
    vals, vecs = np.linalg.eigh(R[:2, :2])
    return vecs[:, vals > consider_std * consider_std]


def _consider_gain(K: np.ndarray, weak: np.ndarray) -> np.ndarray:
    """The (15, 3) gain ``K`` of a pose update with its position (dp) and velocity (dv) rows
    cleared along each horizontal unit direction ``d`` of ``weak`` (2, k) (see
    :func:`_weak_directions`): ``K_p <- (I - d d^T) K_p``, the same for K_v (a Schmidt
    "consider" update; the Joseph form of :func:`nav.ekf_models.update` keeps P consistent
    with any gain).

    Measured cause: along a rack aisle the scan leaves the position along the aisle to the
    prior (std capped at 10 m), but the direction it reports is 1 deg off the aisle, from
    the ragged map. The measurement then constrains ``y - 0.02 x``, and with the filter's
    x far less certain than its y, a y innovation moves x by a multiple of itself (the test:
    15 cm for 2 cm at std 0.3 m along, 1 cm across): the estimate along the aisle jumped
    2-4 cm per scan with its velocity right to 2 cm/s (warehouse seed 3 at 346-352 s). With
    it, 4 whole warehouse explores: slam_ate_rmse_m 34.5 / 11.9 / 19.6 / 13.2 cm against
    37.4 / 24.2 / 15.7 / 13.6 (docs/ekf.md)."""
    if weak.shape[1] == 0:
        return K
    keep = np.eye(2) - weak @ weak.T
    K = K.copy()
    K[0:2] = keep @ K[0:2]
    K[3:5] = keep @ K[3:5]
    return K


def _inflated(P: np.ndarray, alpha: float, weak: np.ndarray) -> np.ndarray:
    """(15, 15) ``P`` inflated by ``alpha`` except its position and velocity along the
    horizontal unit directions of ``weak`` (2, k): ``T P T^T`` with ``T = sqrt(alpha) I``
    but ``I`` on those directions, so correlations scale with their states' stds."""
    if weak.shape[1] == 0:
        return P * alpha
    s = math.sqrt(alpha)
    block = s * np.eye(2) + (1.0 - s) * (weak @ weak.T)
    T = np.eye(15) * s
    T[0:2, 0:2] = block
    T[3:5, 3:5] = block
    return T @ P @ T.T


class ErrorStateEkf:
    """15-state error-state EKF (Solà 2017) on IMU, compass, IR altimeter and scan-match poses.

    Attributes after each gated update (filterpy style): ``y``, ``S``, ``K``, ``nis``; the
    latest per sensor in ``last_update[sensor]`` (:class:`UpdateDiagnostics`).

    Parameters
    ----------
    config
        Noise, gating, health and buffer settings.
    """

    def __init__(self, config: EkfConfig) -> None:
        self.config = config
        self._thresholds = {m: float(chi2.ppf(config.gate_probability, m)) for m in (1, 2, 3, 4)}
        self._timeouts = {
            "compass": config.compass_timeout,
            "altimeter": config.altimeter_timeout,
            "pose": config.pose_timeout,
        }  # [s]
        self._x = np.zeros(16)
        self._x[9] = 1.0
        self._P = np.eye(15)
        self._t = math.nan
        self._gyro: np.ndarray | None = None
        self._accel: np.ndarray | None = None
        self._dt = 0.0
        self._history: deque[_Step] = deque()
        self._counters = {s: _SensorCounters(0.0) for s in _UPDATES}
        self._q_cache: dict[float, np.ndarray] = {}  # dt [s] -> (15, 15) Q
        self._drag_on = any(config.drag_per_mass)  # rotor-drag fusion configured
        self._drag_sum = [0.0, 0.0]  # [m/s^2] accelerometer x, y summed over the window
        self._drag_n = 0  # readings in the window
        self._drag_t0 = math.nan  # [s] window start
        self._initialized = False
        self.y = np.zeros(0)
        self.S = np.zeros((0, 0))
        self.K = np.zeros((15, 0))
        self.nis = math.nan
        self.last_update: dict[str, UpdateDiagnostics] = {}

    # ------------------------------------------------------------------ start-up

    @property
    def initialized(self) -> bool:
        """True once :meth:`initialize` or :meth:`initialize_at_rest` has run."""
        return self._initialized

    def initialize(
        self,
        stamp: float,
        position: np.ndarray,
        velocity: np.ndarray,
        quaternion: np.ndarray,
        covariance: np.ndarray,
        gyro_bias: np.ndarray | None = None,
        accel_bias: np.ndarray | None = None,
        imu: ImuSample | None = None,
    ) -> None:
        """Start the filter from a given state.

        Parameters
        ----------
        stamp
            Filter time [s] (the stamp of the last IMU sample already accounted for).
        position, velocity
            (3,) in W [m], [m/s].
        quaternion
            (4,) world_from_body [x, y, z, w].
        covariance
            (15, 15) error-state covariance.
        gyro_bias, accel_bias
            (3,) in B [rad/s], [m/s^2]; zero when omitted.
        imu
            The IMU sample at ``stamp`` (start of the first interval); when omitted, the first
            interval holds the next sample constant.
        """
        x = np.zeros(16)
        x[0:3] = position
        x[3:6] = velocity
        x[6:10] = np.asarray(quaternion, dtype=float) / np.linalg.norm(quaternion)
        if gyro_bias is not None:
            x[10:13] = gyro_bias
        if accel_bias is not None:
            x[13:16] = accel_bias
        P = np.array(covariance, dtype=float)
        if P.shape != (15, 15):
            raise ValueError(f"covariance must be (15, 15), got {P.shape}")
        self._x, self._P, self._t = x, 0.5 * (P + P.T), float(stamp)
        self._gyro = None if imu is None else np.asarray(imu.gyro, dtype=float)
        self._accel = None if imu is None else np.asarray(imu.accel, dtype=float)
        self._history.clear()
        self._counters = {s: _SensorCounters(self._t) for s in _UPDATES}
        self.last_update = {}
        self._initialized = True
        if imu is not None:
            self._push_step()

    def initialize_at_rest(
        self,
        imu_samples: Sequence[ImuSample],
        compass_readings: Sequence[CompassReading],
        position: np.ndarray,
    ) -> None:
        """Align on the ground at rest: level from the accelerometer, gyro bias, compass heading.

        With the vehicle still, the mean specific force is ``f = R^T (0, 0, g) + ba`` and the
        mean gyro reads the bias. Roll and pitch follow from the direction of ``f``
        (``roll = atan2(f_y, f_z)``, ``pitch = atan2(-f_x, hypot(f_y, f_z))``), the gyro bias is
        the mean rate (Earth rate, 7e-5 rad/s, is ignored), and the accel bias along gravity is
        ``|f| - g``; the horizontal accel bias is indistinguishable from tilt at rest, so it
        stays at zero and the covariance carries the correlation: the prior (wide tilt,
        ``init_accel_bias_std`` bias) is conditioned on ``0 = [f_g]x dtheta + dba + n`` with
        ``n`` the mean's noise. The heading is the tilt-compensated mean field; its variance
        comes from a compass update (with the tilt coupling) on a wide yaw prior.

        Parameters
        ----------
        imu_samples
            At-rest IMU samples (e.g. the first 2 s), in stamp order.
        compass_readings
            At-rest compass readings from the same interval.
        position
            (3,) known start position of the body origin in W [m].
        """
        if len(imu_samples) < 2 or len(compass_readings) < 1:
            raise ValueError("initialize_at_rest needs >= 2 IMU samples and >= 1 compass reading")
        cfg = self.config
        gyro = np.array([s.gyro for s in imu_samples], dtype=float)
        accel = np.array([s.accel for s in imu_samples], dtype=float)
        mag = np.mean(np.array([c.field for c in compass_readings], dtype=float), axis=0)
        n = gyro.shape[0]
        duration = imu_samples[-1].stamp - imu_samples[0].stamp
        rate = (n - 1) / duration if duration > 0 else 200.0
        f = accel.mean(axis=0)
        roll = math.atan2(f[1], f[2])
        pitch = math.atan2(-f[0], math.hypot(f[1], f[2]))
        # heading: tilt-compensate the mean field with the level just found
        q_level = em.quat_from_euler(roll, pitch, 0.0)
        u = em.quat_to_matrix(q_level) @ mag
        yaw = wrap_angle(math.atan2(u[0], u[1]) - cfg.declination)
        q = em.quat_from_euler(roll, pitch, yaw)
        fn = float(np.linalg.norm(f))
        ba = (fn - cfg.gravity) * f / fn
        bg = gyro.mean(axis=0)
        x = np.zeros(16)
        x[0:3] = position
        x[6:10] = q
        x[10:13] = bg
        x[13:16] = ba
        # covariance: wide attitude prior conditioned on the mean specific force ...
        P = np.zeros((15, 15))
        P[0:3, 0:3] = np.eye(3) * cfg.init_position_std**2
        P[3:6, 3:6] = np.eye(3) * cfg.init_velocity_std**2
        P[6:9, 6:9] = np.eye(3) * 1.0  # [rad^2] before conditioning
        P[9:12, 9:12] = np.eye(3) * max(
            cfg.gyro_noise_density**2 * rate / n, cfg.init_gyro_bias_std**2
        )
        P[12:15, 12:15] = np.eye(3) * cfg.init_accel_bias_std**2
        fg = em.quat_to_matrix(q).T @ np.array([0.0, 0.0, cfg.gravity])
        H = np.zeros((3, 15))
        H[:, 6:9] = np.array([[0.0, -fg[2], fg[1]], [fg[2], 0.0, -fg[0]], [-fg[1], fg[0], 0.0]])
        H[:, 12:15] = np.eye(3)
        R = np.eye(3) * (cfg.accel_noise_density**2 * rate / n)
        P = _covariance_update(P, H, R)
        # ... then conditioned on the mean compass reading (zero innovation by construction)
        _, Hc, Rc, _ = em.compass_model(
            x,
            mag,
            cfg.declination,
            cfg.compass_field_std / math.sqrt(len(compass_readings)),
            cfg.compass_heading_std,
        )
        P = _covariance_update(P, Hc, Rc)
        self.initialize(imu_samples[-1].stamp, x[0:3], x[3:6], q, P, bg, ba, imu=imu_samples[-1])

    # ------------------------------------------------------------------ prediction

    def add_imu(self, sample: ImuSample) -> None:
        """Predict to ``sample.stamp`` with the interval's two bounding IMU samples."""
        if not self._initialized:
            raise RuntimeError("ErrorStateEkf: initialize() or initialize_at_rest() first")
        dt = sample.stamp - self._t
        if dt <= 0.0:
            raise ValueError(f"IMU stamp {sample.stamp} not after filter time {self._t}")
        gyro = np.asarray(sample.gyro, dtype=float)
        accel = np.asarray(sample.accel, dtype=float)
        g0 = gyro if self._gyro is None else self._gyro
        a0 = accel if self._accel is None else self._accel
        self._x, self._P = em.predict(
            self._x, self._P, g0, a0, gyro, accel, dt, self._Q(dt), self.config.gravity
        )
        self._t = float(sample.stamp)
        self._dt = dt
        self._gyro, self._accel = gyro, accel
        self._push_step()
        if self._drag_on:
            self._accumulate_drag(accel)

    def _accumulate_drag(self, accel: np.ndarray) -> None:
        """Average the body x/y accelerometer readings while airborne; every
        ``drag_window_s`` fuse their mean as a rotor-drag measurement (:func:`em.drag_model`):
        it observes the body velocity, so along a corridor the scan matcher cannot see, the
        velocity error stays bounded instead of random-walking."""
        cfg = self.config
        if self._x[2] - cfg.floor_z < cfg.drag_min_height:
            self._drag_n = 0  # on or near the ground: the floor pushes back
            return
        if self._drag_n == 0:
            self._drag_t0 = self._t - self._dt
            self._drag_sum = [0.0, 0.0]
        self._drag_sum[0] += float(accel[0])
        self._drag_sum[1] += float(accel[1])
        self._drag_n += 1
        span = self._t - self._drag_t0
        if span >= cfg.drag_window_s - 1e-9:
            n = self._drag_n
            mean = np.array(self._drag_sum) / n
            variance = cfg.accel_noise_density**2 / span + cfg.drag_model_std**2
            self._drag_n = 0
            self._add("drag", self._t, (mean, variance))

    def _Q(self, dt: float) -> np.ndarray:
        # keyed by the exact dt: IMU stamps are sums of float periods, so the intervals take a
        # handful of values that differ in their last bits (15 in 40 s at 200 Hz)
        Q = self._q_cache.get(dt)
        if Q is None:
            c = self.config
            Q = em.process_noise(
                dt,
                c.gyro_noise_density,
                c.accel_noise_density,
                c.gyro_bias_random_walk,
                c.accel_bias_random_walk,
            )
            if len(self._q_cache) >= 64:  # irregular stamps: keep the cache bounded
                self._q_cache.clear()
            self._q_cache[dt] = Q
        return Q

    def _push_step(self) -> None:
        # no copies: the filter replaces ``_x`` and ``_P`` by new arrays at every predict,
        # update and inflation, it never writes into them, so the buffer can share them
        assert self._gyro is not None and self._accel is not None
        self._history.append(_Step(self._t, self._x, self._P, self._gyro, self._accel))
        oldest = self._t - self.config.history_s
        while len(self._history) > 2 and self._history[1].stamp <= oldest:
            self._history.popleft()

    # ------------------------------------------------------------------ measurements

    def add_compass(self, reading: CompassReading) -> bool:
        """Fuse a compass reading at its stamp; True when it was accepted."""
        return self._add("compass", reading.stamp, reading)

    def compass_heading(self, reading: CompassReading) -> tuple[float, float] | None:
        """The reading's own tilt-compensated heading: (yaw in W [rad], std [rad]), with the
        filter's current roll and pitch (``psi_m = psi_hat + y`` of
        :func:`nav.ekf_models.compass_model`); None in a field too weak to use."""
        y, _, R, horizontal = self._compass_model(self._x, reading)
        if horizontal < self.config.compass_min_horizontal_field:
            return None
        yaw = float(yaw_from_quaternion(self._x[6:10]))
        return float(wrap_angle(yaw + y[0])), math.sqrt(float(R[0, 0]))

    def _compass_model(
        self, x: np.ndarray, reading: CompassReading
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """:func:`nav.ekf_models.compass_model` of ``reading`` at the (16,) state ``x`` with
        the configured field, declination and noise."""
        cfg = self.config
        field_b = np.asarray(reading.field, dtype=float)
        return em.compass_model(
            x, field_b, cfg.declination, cfg.compass_field_std, cfg.compass_heading_std
        )

    def add_range(self, reading: RangeReading) -> bool:
        """Fuse an IR altimeter reading at its stamp (only when valid and not too tilted)."""
        return self._add("altimeter", reading.stamp, reading)

    def add_rest(self, stamp: float, rest_z: float) -> bool:
        """Fuse "resting on the floor" (the mission has landed): zero velocity and the body
        origin at ``rest_z`` [m] (:func:`nav.ekf_models.rest_model`). On the ground the
        altimeter reads below its range, so without this the height would drift."""
        return self._add("rest", stamp, float(rest_z))

    def add_pose(self, measurement: PoseMeasurement) -> bool:
        """Fuse a scan-match pose at the stamp of its scan (replaying the IMU since then)."""
        return self._add("pose", measurement.stamp, measurement)

    def skip_pose(self, stamp: float) -> None:
        """A scan at ``stamp`` [s] had too few returns within the laser's range to match (open
        space): the pose stream is alive with nothing to say. Counted as skipped and usable
        for the timeout, as an out-of-range altimeter reading is; the filter dead-reckons and
        its growing horizontal std (``max_horizontal_std``) decides its health."""
        self._counters["pose"].skip(stamp, usable=True)

    def _add(self, sensor: str, stamp: float, msg: object) -> bool:
        if not self._initialized:
            raise RuntimeError("ErrorStateEkf: initialize() or initialize_at_rest() first")
        stamp = float(stamp)
        c = self._counters[sensor]
        if stamp <= c.last_stamp:
            c.out_of_order += 1
            return False
        half = 0.5 * self._dt
        if stamp >= self._t - half or not self._history:
            c.last_stamp = stamp
            accepted = self._fuse(sensor, stamp, msg, record=True, late=False)
            if self._history:
                self._history[-1].events.append((stamp, sensor, msg))
            return accepted
        # late: find the buffered step nearest at or before the stamp
        idx = -1
        for i in range(len(self._history) - 1, -1, -1):
            if self._history[i].stamp <= stamp + half:
                idx = i
                break
        if idx < 0 or stamp < self._history[0].stamp - half:
            c.too_old += 1
            return False
        c.last_stamp = stamp
        return self._replay_from(idx, sensor, stamp, msg)

    def _replay_from(self, idx: int, sensor: str, stamp: float, msg: object) -> bool:
        """Rewind to buffered step ``idx``, fuse the late message there, re-predict to now."""
        steps = self._history
        step = steps[idx]
        self._x, self._P = step.x.copy(), step.P.copy()
        # insert after the buffered events with stamps <= its own
        pos = len(step.events)
        for j, ev in enumerate(step.events):
            if ev[0] > stamp:
                pos = j
                break
        step.events.insert(pos, (stamp, sensor, msg))
        accepted = False
        for j, (s, name, m) in enumerate(step.events):
            if j == pos:
                accepted = self._fuse(name, s, m, record=True, late=True)
            else:
                self._fuse(name, s, m, record=False, late=True)
        prev = step
        for k in range(idx + 1, len(steps)):
            cur = steps[k]
            dt = cur.stamp - prev.stamp
            self._x, self._P = em.predict(
                self._x,
                self._P,
                prev.gyro,
                prev.accel,
                cur.gyro,
                cur.accel,
                dt,
                self._Q(dt),
                self.config.gravity,
            )
            cur.x, cur.P = self._x, self._P  # fresh arrays from predict (see _push_step)
            for s, name, m in cur.events:
                self._fuse(name, s, m, record=False, late=True)
            prev = cur
        return accepted

    def _fuse(self, sensor: str, stamp: float, msg: object, record: bool, late: bool) -> bool:
        """Model, gate and (if accepted) apply one measurement to the current state."""
        cfg = self.config
        c = self._counters[sensor]
        x = self._x
        if sensor == "pose":
            assert isinstance(msg, PoseMeasurement)
            y, H, R = em.pose_model(x, msg.pose, msg.covariance)
        elif sensor == "drag":
            assert isinstance(msg, tuple)
            y, H, R = em.drag_model(
                x, msg[0], cfg.drag_per_mass, msg[1], cfg.drag_coefficient_rel_std
            )
        elif sensor == "rest":
            assert isinstance(msg, float)
            y, H, R = em.rest_model(x, msg, cfg.rest_velocity_std, cfg.rest_height_std)
        elif sensor == "altimeter":
            assert isinstance(msg, RangeReading)
            r22 = 1.0 - 2.0 * (x[6] * x[6] + x[7] * x[7])
            if not msg.valid or r22 < math.cos(cfg.altimeter_max_tilt):
                if record:
                    c.skip(stamp, usable=True)
                return False
            y, H, R = em.altimeter_model(x, msg.range_m, cfg.floor_z, cfg.altimeter_std)
        else:
            assert isinstance(msg, CompassReading)
            y, H, R, horizontal = self._compass_model(x, msg)
            if horizontal < cfg.compass_min_horizontal_field:
                if record:
                    c.skip(stamp, usable=False)
                return False
        S, K, nis = em.innovation(self._P, y, H, R)
        weak = _NO_DIRECTIONS  # only a scan match is blind along a direction
        if sensor == "pose":
            weak = _weak_directions(R, cfg.pose_consider_std)
            K = _consider_gain(K, weak)
        threshold = self._thresholds[y.shape[0]]
        # resting on the floor is known, not measured: never gated (after a touchdown the
        # prediction may be far off, and the gate would then refuse the one fix there is)
        accepted = bool(nis <= threshold) or sensor == "rest"
        if accepted:
            self._x, self._P, _ = em.update(x, self._P, y, H, R, K)
        if record:
            if accepted:
                c.accepted += 1
                c.consecutive = 0
                c.last_accepted = stamp
                c.last_usable = max(c.last_usable, stamp)
            else:
                c.rejected += 1
                c.consecutive += 1
                self._fade(sensor, c.consecutive, weak)
                K = np.zeros((15, y.shape[0]))
            c.last_nis = nis
            self.y, self.S, self.K, self.nis = y, S, K, nis
            self.last_update[sensor] = UpdateDiagnostics(
                stamp, sensor, y, S, K, nis, threshold, accepted, late
            )
        return accepted

    def _fade(self, sensor: str, consecutive: int, weak: np.ndarray) -> None:
        """Fading memory after a run of gate failures of a trusted absolute sensor, except
        where the refused measurement is blind.

        An unmodelled jump (an IMU bias step, a knock) makes the prediction diverge while its
        covariance stays small; the gate then rejects every scan-match pose and the filter
        never recovers. From the ``inflate_after_rejections``-th rejection in a row on, ``P``
        is multiplied by ``inflation_factor`` (the fading-memory filter, Fagin 1964 /
        Sorenson & Sacks 1971: P' = alpha P keeps the correlations, so the accepted update
        also corrects velocity and biases), until a measurement passes the gate again or the
        run's total inflation reaches ``max_inflation``. The position and velocity along the
        measurement's ``weak`` (2, k) directions (a scan along a rack aisle) are left as they
        are (:func:`_inflated`): nothing the refused scans say is about them, and multiplying
        them took the std along a warehouse hall from 0.27 to 1.08 m, past
        ``max_horizontal_std``, and the mission aborted (docs/ekf.md).
        """
        cfg = self.config
        n = cfg.inflate_after_rejections
        if n <= 0 or sensor not in cfg.inflate_sensors or consecutive < n:
            return
        # the first inflation of a run of rejections starts the count; bounded, because an
        # unbounded P (4^k after k rejections) takes the attitude block with it, past what
        # the linearisation holds: a filter fed aliased poses then diverged by kilometres
        done = cfg.inflation_factor ** (consecutive - n)
        if done * cfg.inflation_factor <= cfg.max_inflation:
            self._P = _inflated(self._P, cfg.inflation_factor, weak)

    # ------------------------------------------------------------------ outputs

    @property
    def stamp(self) -> float:
        """Filter time [s]: the stamp of the newest IMU sample."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """(16,) copy of the nominal state (layout in :mod:`nav.ekf_models`)."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """(15, 15) copy of the error-state covariance."""
        return self._P.copy()

    def estimate(self) -> StateEstimate:
        """The current belief as a :class:`nav.msgs.StateEstimate` at the filter time."""
        x = self._x
        gyro = np.zeros(3) if self._gyro is None else self._gyro
        return StateEstimate(
            stamp=self._t,
            position=x[0:3].copy(),
            velocity=x[3:6].copy(),
            quaternion=x[6:10].copy(),
            angular_velocity=gyro - x[10:13],
            # shared, not copied: the filter never writes into its arrays, it replaces them
            covariance=self._P,
            healthy=self._healthy(),
        )

    def _healthy(self) -> bool:
        """``self.health.healthy`` without building the per-sensor snapshots (the hot path)."""
        cfg = self.config
        if not self._initialized:
            return False
        # a nan or inf anywhere makes the sums non-finite (one reduction each, not a mask)
        if not math.isfinite(float(self._x.sum()) + float(self._P.sum())):
            return False
        if math.sqrt(max(self._P[0, 0], self._P[1, 1])) > cfg.max_horizontal_std:
            return False
        timeouts = self._timeouts
        for name in cfg.required_sensors:
            c = self._counters[name]
            if not (
                c.consecutive < cfg.max_consecutive_rejections
                and self._t - c.last_usable <= timeouts[name]
            ):
                return False
        return True

    @property
    def health(self) -> EkfHealth:
        """Per-sensor counters and health flags, and the overall flag, at the filter time."""
        cfg = self.config
        timeouts = {
            "compass": cfg.compass_timeout,
            "altimeter": cfg.altimeter_timeout,
            "pose": cfg.pose_timeout,
        }
        per: dict[str, SensorHealth] = {}
        for name in SENSORS:
            c = self._counters[name]
            ok = (
                c.consecutive < cfg.max_consecutive_rejections
                and self._t - c.last_usable <= timeouts[name]
            )
            per[name] = SensorHealth(
                c.accepted,
                c.rejected,
                c.skipped,
                c.too_old,
                c.out_of_order,
                c.consecutive,
                c.last_accepted,
                c.last_nis,
                bool(ok),
            )
        finite = bool(np.all(np.isfinite(self._x)) and np.all(np.isfinite(self._P)))
        horizontal_std = math.sqrt(max(self._P[0, 0], self._P[1, 1])) if finite else math.inf
        healthy = (
            self._initialized
            and finite
            and horizontal_std <= cfg.max_horizontal_std
            and all(per[s].healthy for s in cfg.required_sensors)
        )
        return EkfHealth(self._t, per["compass"], per["altimeter"], per["pose"], bool(healthy))


def _covariance_update(P: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Joseph-form covariance of a Kalman update with zero innovation (used at start-up)."""
    _, P1 = kf_update(np.zeros(P.shape[0]), P, np.zeros(H.shape[0]), R, H)
    return 0.5 * (P1 + P1.T)

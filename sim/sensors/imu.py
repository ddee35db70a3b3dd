"""A cheap MEMS IMU: 3-axis gyroscope and accelerometer in the body frame.

Per axis, at sample ``k`` with period ``dt = 1 / rate_hz``::

    gyro_k  = q(sat(omega_k + b_g0 + b_g,k + sigma_g n_k))       b_g,k+1 = b_g,k + s_g w_k
    accel_k = q(sat(f_k     + b_a0 + b_a,k + sigma_a m_k))       b_a,k+1 = b_a,k + s_a v_k

``omega`` is the true body rate and ``f`` the true specific force (acceleration minus
gravity, in B: +9.81 m/s^2 on z at rest), both given by the caller. ``n, m, w, v`` are
independent standard normals. White noise: a noise density ``N`` [unit/sqrt(Hz)] sampled at
``rate_hz`` has ``sigma = N sqrt(rate_hz)`` (the sensor's bandwidth taken as the Nyquist
frequency). Bias random walk with density ``K`` [unit/s/sqrt(Hz) = unit/sqrt(s)]: the bias
after ``t`` seconds has standard deviation ``K sqrt(t)``, so ``s = K sqrt(dt)``. ``b_0`` is the
constant turn-on bias: the configured value plus a draw with the configured spread, made
once at construction. ``sat`` clips to the full-scale range and ``q`` rounds to the 16-bit
ADC step (full scale / 32768).

Defaults: InvenSense MPU-6000 (gyro 0.005 deg/s/sqrt(Hz), +-2000 deg/s; accelerometer
400 ug/sqrt(Hz), +-16 g), sources in docs/sensors.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nav.jit import kernel
from nav.msgs import ImuSample

G0 = 9.80665  # [m/s^2] standard gravity (the g in the datasheet's units)


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """IMU parameters (defaults: MPU-6000 datasheet; see docs/sensors.md)."""

    rate_hz: float = 200.0  # [Hz] sample rate
    gyro_noise_density: float = math.radians(0.005)  # [rad/s/sqrt(Hz)]
    accel_noise_density: float = 400e-6 * G0  # [m/s^2/sqrt(Hz)]
    gyro_bias_rw: float = 1e-4  # [rad/s/sqrt(s)] gyro bias random walk density
    accel_bias_rw: float = 1e-3  # [m/s^2/sqrt(s)] accelerometer bias random walk density
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [rad/s] fixed turn-on bias in B
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s^2] fixed turn-on bias in B
    gyro_bias_sigma: float = math.radians(0.5)  # [rad/s] spread of the random turn-on bias
    accel_bias_sigma: float = 0.05  # [m/s^2] spread of the random turn-on bias
    gyro_range: float = math.radians(2000.0)  # [rad/s] full scale (saturation)
    accel_range: float = 16.0 * G0  # [m/s^2] full scale (saturation)
    adc_bits: int = 16  # [-] quantisation: step = full scale / 2^(bits-1); 0 = none


class Imu:
    """A simulated IMU with its bias state.

    Parameters
    ----------
    config
        The noise, bias and range parameters.
    rng
        The run's random generator; the random part of the turn-on bias is drawn here.
    """

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        dt = 1.0 / config.rate_hz
        self.dt = dt  # [s] sample period
        gyro = np.asarray(config.gyro_bias, dtype=float) + (
            config.gyro_bias_sigma * rng.standard_normal(3)
        )  # (3,) [rad/s]
        accel = np.asarray(config.accel_bias, dtype=float) + (
            config.accel_bias_sigma * rng.standard_normal(3)
        )  # (3,) [m/s^2]
        # (6,) turn-on and random-walk parts of the biases: gyro [rad/s], then accelerometer
        # [m/s^2]
        self._turn_on = np.concatenate([gyro, accel])
        self._walk_state = np.zeros(6)
        rate = config.rate_hz
        self._sigma = np.array(
            [config.gyro_noise_density * math.sqrt(rate)] * 3
            + [config.accel_noise_density * math.sqrt(rate)] * 3
        )
        self._walk = np.array(
            [config.gyro_bias_rw * math.sqrt(dt)] * 3 + [config.accel_bias_rw * math.sqrt(dt)] * 3
        )
        self._range = np.array([config.gyro_range] * 3 + [config.accel_range] * 3)
        if config.adc_bits > 0:
            self._step = self._range / float(2 ** (config.adc_bits - 1))
        else:
            self._step = np.zeros(6)

    @property
    def turn_on_gyro_bias(self) -> np.ndarray:
        """(3,) constant turn-on gyro bias [rad/s] (configured + drawn)."""
        return self._turn_on[:3].copy()

    @property
    def turn_on_accel_bias(self) -> np.ndarray:
        """(3,) constant turn-on accelerometer bias [m/s^2] (configured + drawn)."""
        return self._turn_on[3:].copy()

    @property
    def gyro_walk(self) -> np.ndarray:
        """(3,) random-walk part of the gyro bias now [rad/s]."""
        return self._walk_state[:3].copy()

    @property
    def accel_walk(self) -> np.ndarray:
        """(3,) random-walk part of the accelerometer bias now [m/s^2]."""
        return self._walk_state[3:].copy()

    @property
    def gyro_bias(self) -> np.ndarray:
        """(3,) total gyro bias now [rad/s] (turn-on + random walk)."""
        return self.turn_on_gyro_bias + self.gyro_walk

    @property
    def accel_bias(self) -> np.ndarray:
        """(3,) total accelerometer bias now [m/s^2] (turn-on + random walk)."""
        return self.turn_on_accel_bias + self.accel_walk

    def measure_many(
        self, specific_force: np.ndarray, body_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Consecutive samples from true values; advances the bias state.

        Identical, bit for bit, to calling :meth:`measure` once per row.

        Parameters
        ----------
        specific_force
            (N, 3) true specific force in B [m/s^2].
        body_rate
            (N, 3) true angular rate of B w.r.t. W, in B [rad/s].

        Returns
        -------
        gyro (N, 3) [rad/s] and accel (N, 3) [m/s^2] readings in B.
        """
        f = np.atleast_2d(np.asarray(specific_force, dtype=float))
        w = np.atleast_2d(np.asarray(body_rate, dtype=float))
        if f.shape != w.shape or f.shape[1:] != (3,):
            raise ValueError(f"need (N, 3) arrays, got {f.shape} and {w.shape}")
        n = f.shape[0]
        z = self.rng.standard_normal((n, 12))  # per sample: 6 white-noise, 6 walk increments
        walk0 = self._walk_state
        steps = z[:, 6:] * self._walk
        # bias during sample k: the walk after k increments (sample 0 uses the current state);
        # a sequential cumulative sum, so N samples at once add up exactly as N single calls
        walks = np.cumsum(np.vstack([walk0[None, :], steps]), axis=0)
        walk = walks[:-1]
        truth = np.hstack([w, f])
        raw = truth + self._turn_on + walk + z[:, :6] * self._sigma
        raw = np.clip(raw, -self._range, self._range)
        q = self._step > 0
        raw[:, q] = np.round(raw[:, q] / self._step[q]) * self._step[q]
        self._walk_state = walks[-1].copy()
        return raw[:, :3], raw[:, 3:]

    def measure(self, stamp: float, specific_force: np.ndarray, body_rate: np.ndarray) -> ImuSample:
        """One sample at ``stamp`` [s] from the true specific force (3,) [m/s^2] and body rate
        (3,) [rad/s], both in B; advances the bias state by one period.

        The same draws and the same arithmetic, in the same order, as :meth:`measure_many`
        with one row (bit for bit), in one compiled kernel (:func:`_sample`).
        """
        z = self.rng.standard_normal(12)  # 6 white-noise, 6 walk increments
        raw = _sample(
            z, self._walk_state, self._turn_on, np.asarray(body_rate, dtype=float),
            np.asarray(specific_force, dtype=float), self._sigma, self._walk, self._range,
            self._step,
        )  # fmt: skip
        return ImuSample(stamp=float(stamp), gyro=raw[:3], accel=raw[3:])


@kernel
def _sample(
    z: np.ndarray,
    walk: np.ndarray,
    turn_on: np.ndarray,
    rate: np.ndarray,
    force: np.ndarray,
    sigma: np.ndarray,
    walk_step: np.ndarray,
    full_scale: np.ndarray,
    adc_step: np.ndarray,
) -> np.ndarray:
    """(6,) gyro [rad/s] and accelerometer [m/s^2] reading of one sample; advances ``walk``.

    Parameters
    ----------
    z
        (12,) standard normals: 6 white-noise draws, then 6 walk increments.
    walk
        (6,) random-walk bias (gyro, accel) in B, updated in place.
    turn_on
        (6,) turn-on bias.
    rate, force
        (3,) true body rate [rad/s] and specific force [m/s^2] in B.
    sigma, walk_step, full_scale, adc_step
        (6,) white-noise std, walk increment std, saturation and ADC step (0: none).
    """
    raw = np.empty(6)
    for i in range(6):
        truth = rate[i] if i < 3 else force[i - 3]
        v = truth + turn_on[i] + walk[i] + z[i] * sigma[i]
        v = min(max(v, -full_scale[i]), full_scale[i])
        if adc_step[i] > 0.0:
            v = np.rint(v / adc_step[i]) * adc_step[i]
        raw[i] = v
        walk[i] = walk[i] + z[6 + i] * walk_step[i]
    return raw

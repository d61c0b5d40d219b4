"""A compact built-in drive: a rover climbing from flat ground onto a sandy slope.

This is the small stand-in world that ``slipmon demo`` runs when no scenario is
given; the full terramechanics world lives in :mod:`monitor.sim.world`.

Physics (per time step, quasi-static):

* slope angle theta(x) along the path (flat approach, then a constant slope);
* load per wheel W_i from the suspension lever rule at the slope angle (the same
  :class:`~monitor.indicators.equations.SuspensionLoads` as the world and the CI: climbing
  unloads the front wheels and loads the centre and rear ones);
* resistance: gravity along the slope m g sin(theta) plus Bekker compaction
  resistance per wheel (Wong 2001, Eq. 2.64) from the static sinkage;
* thrust per wheel from the Janosi-Hanamoto shear law integrated over the contact
  length l_i (Wong 2001, Eq. 2.56): F_i(s) = F_max,i [1 - K/(s l_i) (1 - exp(-s l_i / K))],
  F_max,i = A_i c + W_i tan(phi) (Eq. 2 of Reina et al.);
* the wheels are speed-controlled at the commanded speed, and the rigid body makes
  their slip common: s solves sum_i F_i(s) = resistance (s = 1 when even full slip
  cannot provide it: the rover stalls);
* motor current from each wheel's torque through the rover's motor model.

Sensors: cumulative encoder counts (quantised), steering angles, motor currents
(noise + ripple), z gyro (bias + noise), attitude from the IMU (noise), the drive
command, and ground truth (ground speed, slip, AWS flag as in the paper: measured
speed differs from the nominal speed by more than ``aws_threshold``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from monitor.config import GRAVITY_M_S2, RoverConfig, SoilConfig
from monitor.indicators import equations as eq
from monitor.messages import DriveCommand, ImuSample, WheelStates

__all__ = ["SimpleDrive", "DriveSample", "simulate_simple_drive"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SimpleDrive:
    """Parameters of the built-in drive (defaults: the paper's 12 deg tilt platform at 6 cm/s)."""

    speed_m_s: float = 0.06
    flat_length_m: float = 2.0
    slope_rad: float = math.radians(12.0)
    duration_s: float = 60.0
    imu_period_s: float | None = None
    aws_threshold: float = 0.2        # truth AWS when |v - v_nominal| > 20 % of v_nominal
    current_noise_a: float = 0.01
    gyro_noise_rad_s: float = 0.002
    gyro_bias_rad_s: float = 0.001
    rate_jitter: float = 0.01         # relative wheel speed-controller jitter (1 sigma)
    seed: int = 1


@dataclass(frozen=True)
class DriveSample:
    """One wheel-period step: the messages the rover publishes and the ground truth."""

    stamp_s: float
    wheels: WheelStates
    imu: tuple[ImuSample, ...]
    cmd: DriveCommand | None
    true_speed_m_s: float
    true_slip: float
    slope_rad: float
    truth_aws: bool


def _thrust_fraction(slip: FloatArray, length_m: FloatArray, k_m: float) -> FloatArray:
    """Janosi-Hanamoto shear integrated over the contact length: F(s)/F_max in [0, 1)."""
    j = np.maximum(slip, 1e-9) * length_m / k_m
    return 1.0 - (1.0 - np.exp(-j)) / j


def simulate_simple_drive(rover: RoverConfig, soil: SoilConfig,
                          drive: SimpleDrive | None = None) -> list[DriveSample]:
    """Run the built-in drive (default: ``SimpleDrive()``); deterministic for a given seed."""
    drive = SimpleDrive() if drive is None else drive
    rng = np.random.default_rng(drive.seed)
    dt = rover.sample_period_s
    imu_dt = drive.imu_period_s or rover.imu_sample_period_s
    n_steps = int(round(drive.duration_s / dt))
    radius = np.array([w.radius_m for w in rover.wheels])
    width = np.array([w.width_m for w in rover.wheels])
    suspension = eq.SuspensionLoads(rover)
    cpr = np.array([w.encoder_counts_per_rev for w in rover.wheels])
    motor_of = [rover.motor_ids.index(w.motor) for w in rover.wheels]
    motors = rover.motors
    k_shear = soil.shear_modulus_m
    n = soil.sinkage_exponent

    # wheel indices of each side in driving order (front first): they share one rut
    ruts = [[rover.wheel_index(w.id) for a in ("front", "center", "rear")
             if (w := rover.wheel(side, a)) is not None] for side in ("left", "right")]
    x = 0.0
    angle = np.zeros(len(rover.wheels))
    bias = drive.gyro_bias_rad_s
    out: list[DriveSample] = []
    next_imu = 0.0
    imu_stamp = 0.0
    for step in range(n_steps):
        t = (step + 1) * dt
        theta = drive.slope_rad if x > drive.flat_length_m else 0.0
        loads = suspension(theta)[0]
        z = np.array([max(float(eq.bekker_static_sinkage(w, b, r, n, soil.k_c, soil.k_phi)), 1e-5)
                      for w, b, r in zip(loads, width, radius, strict=True)])
        z = np.minimum(z, 0.9 * radius)
        contact_angle = np.arccos(1.0 - z / radius)
        length = radius * contact_angle
        f_max = eq.max_tractive_force(width * length, soil.cohesion_pa, loads, soil.friction_angle_rad)
        # Bekker compaction resistance R_c = b (k_c/b + k_phi) z^(n+1) / (n + 1); on a straight drive
        # the center and rear wheels run in the ruts of the wheels ahead (multi-pass), so each
        # only compacts from the rut depth already made to its own sinkage.
        work = width * (soil.k_c / width + soil.k_phi) / (n + 1)
        r_c = np.zeros(len(radius))
        for rut in ruts:
            depth = 0.0
            for i in rut:
                r_c[i] = work[i] * max(z[i] ** (n + 1) - depth ** (n + 1), 0.0)
                depth = max(depth, z[i])
        demand = rover.weight_n * math.sin(theta) + float(np.sum(r_c))

        f_max_now = np.asarray(f_max)

        def total(s: float, f_max: FloatArray = f_max_now, length: FloatArray = length) -> float:
            return float(np.sum(f_max * _thrust_fraction(np.full(len(radius), s), length, k_shear)))

        if demand <= 0:
            slip = 0.0
        elif total(1.0) <= demand:
            slip = 1.0
        else:
            lo, hi = 0.0, 1.0
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if total(mid) < demand else (lo, mid)
            slip = 0.5 * (lo + hi)
        thrust = np.asarray(f_max) * _thrust_fraction(np.full(len(radius), slip), length, k_shear)
        if slip < 1.0:
            thrust = thrust * (demand / max(float(np.sum(thrust)), 1e-12))
        omega_cmd = drive.speed_m_s / radius
        omega = omega_cmd * (1.0 + drive.rate_jitter * rng.standard_normal(len(radius)))
        v_true = drive.speed_m_s * (1.0 - slip)
        x += v_true * dt
        angle += omega * dt
        counts = np.floor(angle / (2 * math.pi) * cpr)
        torque = np.zeros(len(motors))
        for i, m in enumerate(motor_of):
            torque[m] += (thrust[i] + r_c[i]) * radius[i]
        currents = np.array([tq / (mc.gear_ratio * mc.efficiency) / mc.torque_constant_nm_a + mc.no_load_current_a
                             for tq, mc in zip(torque, motors, strict=True)])
        currents = np.abs(currents * (1 + 0.02 * math.sin(2 * math.pi * 7.0 * t))
                          + drive.current_noise_a * rng.standard_normal(len(motors)))
        wheels = WheelStates(stamp_s=t, wheel_ids=rover.wheel_ids, steer_rad=np.zeros(len(radius)), counts=counts,
                             motor_ids=rover.motor_ids, current_a=currents)
        imus = []
        while next_imu <= t + 1e-12:
            imu_stamp = next_imu
            bias += 1e-5 * rng.standard_normal()
            gyro = np.array([0.0, 0.0, bias]) + drive.gyro_noise_rad_s * rng.standard_normal(3)
            acc = np.array([GRAVITY_M_S2 * math.sin(theta), 0.0, GRAVITY_M_S2 * math.cos(theta)])
            imus.append(ImuSample(stamp_s=imu_stamp, gyro_rad_s=gyro, accel_m_s2=acc + 0.02 * rng.standard_normal(3),
                                  roll_rad=0.002 * float(rng.standard_normal()),
                                  pitch_rad=theta + 0.002 * float(rng.standard_normal())))
            next_imu += imu_dt
        cmd = DriveCommand(stamp_s=t, speed_m_s=drive.speed_m_s) if step % 10 == 0 else None
        truth = abs(v_true - drive.speed_m_s) > drive.aws_threshold * drive.speed_m_s
        out.append(DriveSample(stamp_s=t, wheels=wheels, imu=tuple(imus), cmd=cmd, true_speed_m_s=v_true,
                               true_slip=slip, slope_rad=theta, truth_aws=truth))
    return out

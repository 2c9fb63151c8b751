"""Configuration of the factor-graph smoother (graphloc.graph)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, NonNegativeInt, PositiveInt

from graphloc.config.base import Duration, Model, NonNegative, Positive

Backend = Literal["isam2", "fixed_lag", "batch", "batch_fixed_lag"]


class GraphConfig(Model):
    backend: Backend = "isam2"
    # Keyframes: one every keyframe_period, and one at each GNSS fix unless the previous
    # keyframe is closer than min_keyframe_gap (then the fix is attached to that keyframe,
    # moved by the motion preintegrated since it). Short gaps make near-degenerate IMU factors.
    keyframe_period: Positive = 0.1  # s
    gnss_keyframes: bool = True
    min_keyframe_gap: NonNegative = 0.05  # s
    lag: Positive = 5.0  # s, fixed-lag window (also the window kept for recovery)
    factorization: Literal["QR", "CHOLESKY"] = "QR"  # CHOLESKY fails on IMU graphs (notes)
    relinearize_threshold: NonNegative = 0.1
    # Poses: their translation's own threshold (m; None: relinearize_threshold for all),
    # and the GNSS points (bias, antenna, lever arm: linear in their factors) never.
    # husky_bag1 + /fix, isam2: 0.5 instead of None took 8.9x to 12.8x real time and the p99
    # update from 68 to 24 ms, every RMSE within 0.02 m; KITTI's and the simulated
    # scenarios' within 0.01 m (multipath's online 2.6 to 1.6 m). A per-dimension threshold
    # names every key type of graphloc's graphs (backends.py): set None for a graph of other
    # keys (landmarks).
    relinearize_translation_threshold: NonNegative | None = 0.5
    relinearize_skip: PositiveInt = 10
    # Only look for relinearization along the path the new factors touch (cheaper updates).
    partial_relinearization_check: bool = True
    # Back-substitution stops below this change (m, rad). KITTI, 0.1 s keyframes: 0.01
    # instead of 0.001 took isam2's p99 update from 7.0 to 1.4 ms, smoothed RMSE unchanged
    # (1 mm). The fixed-lag backends take it: their states leave the window with the
    # estimate they then have.
    wildfire_threshold: NonNegative = 0.01
    # isam2's: online it reads the newest state alone (the root, always solved), and its
    # finish() re-solves the whole graph (final_relinearization_iterations; with 0 passes,
    # wildfire_threshold is used instead), so what the wildfire leaves stale deep in the
    # tree reaches no output. husky_bag1 + /fix: 0.1 instead of 0.01 took the p99 update
    # from 18.3 to 5.1 ms (reading the newest pose after a relinearization back-substituted
    # most of the tree), every RMSE the same to 0.01 m.
    isam2_wildfire_threshold: NonNegative = 0.1
    batch_max_iterations: PositiveInt = 100
    # isam2's finish(): full relinearization passes over the whole graph (0: none).
    final_relinearization_iterations: NonNegativeInt = 5
    # An IMU whose sensor entry sets no imu_noise: densities from the message variances,
    # and those and the bias random walks multiplied by this (unmodelled errors).
    message_imu_noise_scale: Positive = 10.0
    # When the samples before start-up show their own scatter (20 or more): the white
    # densities from the larger of it and the message's sigma, times this (None: the
    # message's times message_imu_noise_scale, as before).
    measured_imu_noise_scale: Positive | None = 2.0
    # Earth's rotation seen by the gyroscope (deg latitude); None: the datum's, if any.
    earth_rotation_latitude: Annotated[float, Field(ge=-90, le=90)] | None = None
    # An IMU sample is a measurement for this many nominal sample periods; an IMU silent for
    # longer is out, and its last sample is held with these white noise densities: how far
    # a car's acceleration (m/s^2/sqrt(Hz)) and its roll, pitch and yaw rates (rad/s per
    # sqrt(Hz), base_link axes) stray from their last values. Measured on the KITTI drive's
    # real samples, holding one for 1.6 s misses the velocity by 0.8-1.1 m/s RMS, roll and
    # pitch by 0.04-0.05 rad and yaw by 0.17 rad (0.42 at the 95th percentile, a turn's
    # entry): densities 0.6-0.85, 0.035-0.043 and 0.14. A car's roll and pitch stay small;
    # its heading is what a dropout loses.
    imu_max_hold_samples: NonNegative = 3.0
    imu_outage_accel_sigma: Positive = 1.0
    imu_outage_gyro_sigma: tuple[Positive, Positive, Positive] = (0.05, 0.05, 0.2)
    # GNSS position sigma (m, isotropic) replacing the fixes' covariance (None: the
    # sensor's or the message's), for logs whose covariance is a placeholder.
    gnss_sigma: Positive | None = None
    # The GNSS gate (the sensor's pose_rejection_threshold, as the EKF's) lets fixes in again
    # after rejecting every one for this long (s): a gate must not lock a drifted estimate out.
    gnss_gate_reacquire: Duration = 10.0
    # Start-up: GNSS heading needs this much antenna motion between two fixes.
    heading_baseline: Positive = 5.0  # m
    gravity_window: Positive = 1.0  # s of IMU averaged for roll/pitch at start-up
    # Priors on the first state.
    init_position_sigma: Positive = 1e-3  # m, when no absolute position (or height) is measured
    init_yaw_sigma: Positive = 1e-3  # rad, when no heading source is configured (odom frame)
    init_gnss_yaw_sigma: Positive = 0.2  # rad, heading from GNSS motion
    init_roll_pitch_sigma: Positive = 0.05  # rad, from the mean specific force
    init_velocity_sigma: Positive = 1.0  # m/s
    init_accel_bias_sigma: Positive = 0.2  # m/s^2
    init_gyro_bias_sigma: Positive = 0.01  # rad/s
    # A heading source's alignment to ENU (graphloc.alignment): the prior of an unknown
    # offset where the source's first factor puts it (yaw rad, position m), the sigma
    # holding what it cannot move (roll, pitch, height, and an orientation-only source's
    # position), and how often its marginal joins the summary's history (s).
    init_alignment_yaw_sigma: Positive = 3.0
    init_alignment_position_sigma: Positive = 100.0
    alignment_fixed_sigma: Positive = 1e-4
    alignment_record_period: Positive = 1.0
    # An IMU's absolute orientation is fused at one keyframe a period (s; 0: every
    # keyframe): an AHRS's outputs are one filter's estimate, correlated over seconds, not
    # independent at the keyframe rate, and each one fused ties its keyframe to the IMU's
    # alignment. husky_bag1 + /fix, the gaps run: 0.5 instead of 0 made isam2 1.05-1.13x and
    # fixed_lag 1.20-1.35x faster (alternated runs), every RMSE within 0.04 m. The
    # simulator's AHRS errs white, sample by sample: there the offset 30 s on came within
    # 0.44 deg at 0, 0.59 at 0.5, 1.20 at 1.0.
    orientation_period: NonNegative = 0.5
    # Odometry between-factors: directions a twist sensor does not fuse, and the
    # out-of-plane directions of the Ackermann increment (z, roll, pitch), get these rates.
    unfused_twist_sigma: Positive = 10.0  # m/s or rad/s
    ackermann_out_of_plane_sigma: Positive = 0.2  # m/s or rad/s
    twist_min_sigma: Positive = 1e-3  # floor on twist standard deviations
    # Wheel odometry (nav_msgs/Odometry twists): a sigma of this fraction of the speed is
    # added to each fused linear axis (slip, tyre radius; 0: the message's alone).
    odometry_slip_fraction: NonNegative = 0.0
    # Odometry's error need not be white at its message rate: slip and terrain persist for
    # seconds, and many drivers report a placeholder covariance. husky_bag1's wheel speed
    # errs against the GNSS track by 0.2 m/s RMS, correlated over ~1.5 s, where its messages
    # say 0.03 m/s; taken sample by sample as independent, 25 s of it claimed +/-5 cm. The
    # twist and Ackermann between-factors' translation gets a random walk of this density
    # (m^2/s on base_link x, y, z) on top of the messages' covariance. "process_noise": the
    # EKF's process noise on x, y, z (ekf.process_noise_covariance), the room robot_localization
    # leaves its position while it dead-reckons: what reading a robot_localization file sets,
    # so its user's smoother weighs odometry as their filter does. (0, 0, 0): the messages'
    # covariance alone, for odometry whose reported errors are white and honest (the simulator's).
    odometry_random_walk: Literal["process_noise"] | tuple[NonNegative, NonNegative,
                                                           NonNegative] = (0.0, 0.0, 0.0)
    # Wheeled vehicles: base_link moves along the chord of its path, neither sideways
    # (nonholonomic_sigma) nor vertically: a factor between consecutive keyframes (IMU
    # only). Densities of white side-slip and vertical velocity, m/s per sqrt(Hz): the
    # constraint weighs the same at any keyframe period. None: off.
    nonholonomic_sigma: Positive | None = None
    nonholonomic_vertical_sigma: Positive = 0.1
    # two_d_mode: a loose prior on z, roll and pitch at every keyframe.
    planar_z_sigma: Positive = 0.05  # m about the first keyframe's height
    planar_roll_pitch_sigma: Positive = 0.01  # rad
    # Pose marginals of the newest state (and of each state leaving a fixed-lag window):
    # ~0.1-1 ms per call. Velocity and bias marginals too (State.twist_covariance, and
    # tighter priors when the solver is rebuilt) cost two more calls per keyframe.
    covariances: bool = True
    velocity_bias_covariances: bool = False
    # Smoothed states carry their smoothed marginal: isam2's and batch's from the solver
    # at the end (one call a keyframe), fixed-lag's as each leaves the window. Off: the
    # online covariance each had when it was newest (cheaper, and wrong for a smoother).
    smoothed_covariances: bool = True
    # Fixed-lag: the marginals of the states leaving within this many seconds are computed
    # together (one walk of the Bayes tree): 10x cheaper, smoothed over lag - this at least.
    smoothed_covariance_batch: Positive = 1.0  # s

"""The dense SLAM's IMU side (DenseSlam's methods for it, as a mixin): the still start's
gyroscope bias, preintegrated terms between keyframes, the monocular start's gyroscope-only
rotation terms, IMU-predicted keyframe poses, the visual-inertial alignment and the global
visual-inertial BAs (see :mod:`mvrope.slam.slam`)."""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import gtsam
import numpy as np

from mvrope.slam.imu_alignment import align_visual_inertial, refine_inertial_only
from mvrope.slam.imu_preintegration import preintegrate
from mvrope.slam.imu_scale_bound import imu_scale_bound
from mvrope.slam.imu_static import static_gyro_bias
from mvrope.slam.imu_time_offset import estimate_time_offset, shifted_imu
from mvrope.slam.scale_depth import DepthPrior
from mvrope.slam.scale_imu import GyroTerms, ImuTerms

logger = logging.getLogger(__name__)

STILL_FLOW_PX = 0.3
"""With the IMU, frames whose mean flow against the first frame stays below this (full-resolution
px; DIS on two images of a still camera: sensor noise) extend the still start."""


SCALE_BOUND_WARN_REL = 0.01
"""The run warns when the IMU's scale bound on the trajectory exceeds 1 % (the issue's target)."""


class ImuCoupling:
    """DenseSlam's IMU methods; they use its keyframes (kfs), config, imu, imu_noise, T_cam_imu,
    R_nav_world, static_gyro_bias and timings."""

    def _note_stillness(self, timestamp_s: float, mean_flow_px: float) -> None:
        """Extend the still start while a frame barely moves against the first one; at the first
        frame that does, estimate the gyroscope bias over it (:mod:`mvrope.slam.imu_static`)."""
        if mean_flow_px < STILL_FLOW_PX:
            self._still_until = timestamp_s
            return
        self._still_done = True
        if self._still_until is not None:
            self.static_gyro_bias = static_gyro_bias(self.imu, self.kfs[0].timestamp_s, self._still_until,
                                                     self.imu_noise)
            if self.static_gyro_bias is not None:
                logger.info("still start %.2f-%.2f s: gyroscope bias %s rad/s (+- %.1e)", self.static_gyro_bias.t0_s,
                            self.static_gyro_bias.t1_s, np.round(self.static_gyro_bias.gyro_bias_rad_s, 5),
                            self.static_gyro_bias.sigma_rad_s)

    def _pim(self, a: int, b: int):
        """Preintegrated IMU readings between keyframes a and b (positions in self.kfs) about a's
        bias, cached by frame indices."""
        ka, kb = self.kfs[a], self.kfs[b]
        key = (ka.frame_index, kb.frame_index)
        if key not in self._pims:
            t0 = time.perf_counter()
            self._pims[key] = preintegrate(self.imu, ka.timestamp_s, kb.timestamp_s, self.imu_noise, ka.bias)
            self.timings["imu"] += time.perf_counter() - t0
        return self._pims[key]

    def _imu_terms(self, members: list[int], state_free, gravity_free: bool = False,
                   bias_prior: bool = False) -> ImuTerms | None:
        """The IMU terms between consecutive members (None before the alignment). gravity_free
        only where the members are all keyframes (the tilt turns every velocity)."""
        if not self.imu_aligned:
            return None
        pims = tuple((n, n + 1, self._pim(members[n], members[n + 1])) for n in range(len(members) - 1))
        span = self.kfs[members[-1]].timestamp_s - self.kfs[members[0]].timestamp_s
        still, prior_mean, prior_sigma = self.static_gyro_bias, None, None
        if still is not None:  # the still start's bias, its error and the random walk since
            prior_mean = still.gyro_bias_rad_s
            prior_sigma = still.sigma_after(max(span, 1.0), self.imu_noise.gyro_random_walk)  # as bias_sigmas(span)
        return ImuTerms(self.T_cam_imu, self.R_nav_world, pims, np.stack([self.kfs[k].velocity for k in members]),
                        np.stack([self.kfs[k].bias for k in members]), np.asarray(state_free, dtype=bool),
                        gravity_free, self.imu_noise, 0 if bias_prior else None, span, prior_mean, prior_sigma)

    def _gyro_pair(self, i: int, j: int, t0_s: float, t1_s: float):
        """(i, j, R_imu_i_imu_j, covariance) from the gyroscope between two times, bias taken as
        zero with the bias's std at t1 (turn-on bias and random walk) added to the covariance, or
        as the still start's estimate with its error and the random walk since."""
        t0 = time.perf_counter()
        bias, still = None, self.static_gyro_bias
        _, gyro_sigma = self.imu_noise.bias_sigmas(t1_s - self.kfs[0].timestamp_s if self.kfs else 0.0)
        if still is not None:  # the still start's bias, its error and the random walk since
            bias = np.r_[np.zeros(3), still.gyro_bias_rad_s]
            gyro_sigma = still.sigma_after(t1_s - still.t1_s, self.imu_noise.gyro_random_walk)
        pim = preintegrate(self.imu, t0_s, t1_s, self.imu_noise, bias)
        dt = t1_s - t0_s
        cov = pim.preintMeasCov()[:3, :3] + np.eye(3) * (gyro_sigma * dt) ** 2
        self.timings["imu"] += time.perf_counter() - t0
        return i, j, pim.deltaRij().matrix(), cov

    def _gyro_terms(self, members: list[int]) -> GyroTerms:
        pairs = tuple(self._gyro_pair(n, n + 1, self.kfs[members[n]].timestamp_s, self.kfs[members[n + 1]].timestamp_s)
                      for n in range(len(members) - 1))
        return GyroTerms(self.T_cam_imu, pairs)

    def _imu_prediction(self, src, frame_index: int, timestamp_s: float):
        """The new keyframe's pose predicted from the source keyframe's (a DenseSlam keyframe) IMU state, and the IMU
        terms of the motion-only BA (source fixed, new pose, velocity and bias free)."""
        t0 = time.perf_counter()
        pim = preintegrate(self.imu, src.timestamp_s, timestamp_s, self.imu_noise, src.bias)
        self._pims[(src.frame_index, frame_index)] = pim
        T_nav_world = np.eye(4)
        T_nav_world[:3, :3] = self.R_nav_world
        T_nav_imu = T_nav_world @ np.linalg.inv(src.T_cam_world) @ self.T_cam_imu
        bias = gtsam.imuBias.ConstantBias(src.bias[:3], src.bias[3:])
        state = pim.predict(gtsam.NavState(gtsam.Pose3(T_nav_imu), src.velocity), bias)
        T_nav_imu_new = state.pose().matrix()
        T_cam_world = np.linalg.inv(T_nav_world.T @ T_nav_imu_new @ np.linalg.inv(self.T_cam_imu))
        terms = ImuTerms(self.T_cam_imu, self.R_nav_world, ((0, 1, pim),), np.stack([src.velocity, state.velocity()]),
                         np.stack([src.bias, src.bias]), np.array([False, True]), False, self.imu_noise)
        self.timings["imu"] += time.perf_counter() - t0
        return T_cam_world, terms

    def _try_imu_alignment(self) -> None:
        """Align the monocular keyframes with the IMU once enough exist; on success rescale the
        map to metres, set the IMU states and run a global visual-inertial BA."""
        cfg = self.config.imu
        n = len(self.kfs)
        if n < cfg.init_keyframes or self.kfs[-1].timestamp_s - self.kfs[0].timestamp_s < cfg.init_min_s:
            return
        times = np.array([kf.timestamp_s for kf in self.kfs])
        if cfg.estimate_time_offset and self.imu_time_offset is None:
            self._measure_time_offset(times)
        t0 = time.perf_counter()
        T_world_cam = np.stack([np.linalg.inv(kf.T_cam_world) for kf in self.kfs])
        still = self.static_gyro_bias
        alignment = align_visual_inertial(times, T_world_cam, self.T_cam_imu, self.imu, self.imu_noise,
                                          None if still is None else still.gyro_bias_rad_s)
        self.timings["imu"] += time.perf_counter() - t0
        if not alignment.ok:
            self._imu_reason = alignment.reason
            return
        zero = np.zeros((self.grid.h, self.grid.w))
        R = alignment.R_nav_world()
        self._rescale(alignment.scale)
        for kf, v in zip(self.kfs, alignment.velocities_world):
            kf.prior = DepthPrior(zero, zero)  # the monocular gauge is not needed any more
            kf.velocity = R @ v
            kf.bias = np.r_[np.zeros(3), alignment.gyro_bias]
        self.R_nav_world = R
        self._pims.clear()
        span = times[-1] - times[0]
        logger.info("IMU aligned after %d keyframes (%.2f s): scale %.4f", n, span, alignment.scale)
        self._refine_at_s = [times[0] + f * span for f in cfg.refine_span_factors]
        self._refine_visual_inertial(cfg.init_iterations, accel_bias_sigma=cfg.init_accel_bias_sigma)

    def _measure_time_offset(self, times: np.ndarray) -> None:
        """The camera-IMU clock offset from the keyframes so far (once); where significant, the
        IMU's readings are put on the camera's clock (mvrope.slam.imu_time_offset)."""
        still = self.static_gyro_bias
        # the rotations from the images alone: the monocular BA so far also held them to the
        # gyroscope read on the wrong clock (on the test arc that kept 3.7 of a 15 ms offset)
        n = len(self.kfs)
        t0 = time.perf_counter()
        visual = self._bundle_adjust(self._problem(list(range(n)), set(range(1, n))),
                                     replace(self.config.ba, iterations=self.config.imu.init_iterations),
                                     covariance=False, extra=None).problem
        self.timings["ba"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        R_world_cam = np.transpose(visual.T_cam_world[:, :3, :3], (0, 2, 1))
        try:
            est = estimate_time_offset(times, R_world_cam @ self.T_cam_imu[:3, :3], self.imu,
                                       None if still is None else still.gyro_bias_rad_s)
        except ValueError as exc:
            logger.info("camera-IMU time offset not measured: %s", exc)
            return
        finally:
            self.timings["imu"] += time.perf_counter() - t0
        self.imu_time_offset = est
        if est.significant:
            self.imu = shifted_imu(self.imu, est.offset_s)
            self._pims.clear()
            logger.info("camera clock %+.1f ms (+- %.1f) against the IMU's: the IMU is read on the camera's clock",
                        1000 * est.offset_s, 1000 * est.sigma_s)
        else:
            logger.info("camera-IMU time offset %+.1f ms (+- %.1f): not significant, not applied",
                        1000 * est.offset_s, 1000 * est.sigma_s)

    def _rescale(self, factor: float) -> None:
        """Scale the map about the first keyframe's camera (the world origin)."""
        for kf in self.kfs:
            kf.T_cam_world = kf.T_cam_world.copy()
            kf.T_cam_world[:3, 3] *= factor
            kf.inv_depth = kf.inv_depth / factor

    def _refine_visual_inertial(self, iterations: int, accel_bias_sigma: float | None = None) -> None:
        """A global visual-inertial BA over all keyframes (after the inertial-only scale
        refinement, where configured)."""
        t0 = time.perf_counter()
        n = len(self.kfs)
        members = list(range(n))
        T_cw = np.stack([kf.T_cam_world for kf in self.kfs])
        if self.config.imu.inertial_only:
            terms = self._imu_terms(members, [True] * n, True, True)
            if accel_bias_sigma is not None:
                terms = replace(terms, noise=replace(terms.noise, accel_bias_sigma=accel_bias_sigma))
            factor, terms = refine_inertial_only(terms, T_cw)
            self._rescale(factor)
            for k, kf in enumerate(self.kfs):
                kf.velocity, kf.bias = terms.velocities[k], terms.biases[k]
            self.R_nav_world = terms.R_nav_world
            self.timings["imu"] += time.perf_counter() - t0
            logger.info("inertial-only refinement over %d keyframes: scale x %.4f", n, factor)
        t0 = time.perf_counter()
        result = self._bundle_adjust(self._problem(members, set(range(1, n))),
                                     replace(self.config.ba, iterations=iterations), covariance=False,
                                     extra=self._imu_terms(members, [True] * n, True, True))
        self._store(members, result.problem, result.extra)
        self.timings["ba"] += time.perf_counter() - t0

    def _scale_bound(self) -> float | None:
        """The IMU's Cramer-Rao bound on the metric scale over the keyframes as estimated (the
        navigation frame is z up), logged; None with fewer than three keyframes."""
        if len(self.kfs) < 3:
            return None
        T_nav_world = np.eye(4)
        T_nav_world[:3, :3] = self.R_nav_world
        T_nav_cam = np.stack([T_nav_world @ np.linalg.inv(kf.T_cam_world) for kf in self.kfs])
        times = np.array([kf.timestamp_s for kf in self.kfs])
        sigma = imu_scale_bound(times, T_nav_cam, self.T_cam_imu, self.imu, self.imu_noise).sigma_rel
        log = logger.warning if sigma > SCALE_BOUND_WARN_REL else logger.info
        log("the IMU fixes the metric scale to %.2f %% at best on this trajectory (Cramer-Rao bound, 1 sigma)%s",
            100 * sigma, "; more acceleration would pin it better" if sigma > SCALE_BOUND_WARN_REL else "")
        return float(sigma)

"""What the emulated robot and sensor report of the simulated arm: the wrist F/T sensor and the joint encoders.

:class:`~sim_backend.world.physics.SawyerWorld` steps the physics; each physics step it hands these
models the simulator's truth and the step's standard normals, and they keep what an ATI sensor and
Intera's joint_states would report (the models are described in :mod:`sim_backend.world.physics`).

Units: SI (s, rad, rad/s, N, N·m); the wrench in the sensor frame, [Fx Fy Fz Tx Ty Tz].
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from drivers.ati_netft.status import NetFTStatus
from sim_backend.world.plant import JointStatesConfig, encoder_step

SATURATED = int(NetFTStatus.SATURATION_OR_AD_ERROR | NetFTStatus.ERROR_SUMMARY)
"""The status word's bits while a channel is past its calibrated range."""


class WristSensorModel:
    """The F/T sensor: the load clipped at the calibrated range (the status word's saturation bits set
    meanwhile), a first-order low-pass, white noise at the transducer's resolution and a bias drifting
    as a random walk from zero.

    Args:
        config: a :class:`~sim_backend.world.physics.SensorModelConfig`.
        dt_s: the physics step (s), the model's step.
    """

    def __init__(self, config: Any, dt_s: float) -> None:
        fc = config.cutoff_hz
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * fc * dt_s) if fc > 0 else 1.0
        self._sigma = np.array([*config.force_noise_n, *config.torque_noise_nm], dtype=float)
        per_step = math.sqrt(dt_s / 600.0)
        self._drift_sigma = np.array([config.force_drift_n_10min] * 3 + [config.torque_drift_nm_10min] * 3) * per_step
        limits = np.array([*config.force_range_n, *config.torque_range_nm], dtype=float)
        self._range = np.where(limits > 0, limits, np.inf)
        self.filtered = np.zeros(6)
        """The clipped load through the low-pass (N, N·m): the sensor's output before drift and noise."""
        self.drift = np.zeros(6)
        """The bias drift now (N, N·m)."""
        self.status = 0
        """The status word's bits the transducer sets now (saturation; :mod:`drivers.ati_netft.status`)."""
        self.wrench = np.zeros(6)
        """The output (N, N·m): filtered, with drift and noise."""

    def step(self, load: np.ndarray, noise: np.ndarray, walk: np.ndarray) -> None:
        """One physics step with the tool's ``load`` on the sensor (N, N·m) and 6 standard normals
        each for the white noise and the drift's walk."""
        clipped = np.clip(load, -self._range, self._range)
        self.status = SATURATED if bool((clipped != load).any()) else 0
        self.filtered += self._alpha * (clipped - self.filtered)
        self.drift += self._drift_sigma * walk
        self.wrench = self.filtered + self.drift + self._sigma * noise


class JointEncoders:
    """The encoders and the joint_states sampling: each physics step the readings (quantised, noisy
    angles and their filtered backward difference, or the truth itself when not ``measured``), and at
    ``publish_hz`` a sample of them, what the robot reports.

    Args:
        config: the joint_states settings.
        start_q: the joints' angles at construction (rad).
        dt_s: the physics step (s).
    """

    def __init__(self, config: JointStatesConfig, start_q: np.ndarray, dt_s: float) -> None:
        self.config, self._dt = config, dt_s
        self._resolution = 2.0 * math.pi / config.encoder_counts_per_rev if config.encoder_counts_per_rev else 0.0
        fv = config.velocity_filter_hz
        self._beta = 1.0 - math.exp(-2.0 * math.pi * fv * dt_s) if fv > 0 else 1.0
        self._sample_per_step = config.publish_hz * dt_s
        self._sample_acc = 0.0
        self._noise = np.zeros(7)
        self.q_measured = np.array(start_q, dtype=float)
        """This step's readings (rad): what Intera's own loops use."""
        self.dq_measured = np.zeros(7)
        """This step's velocity (rad/s)."""
        self.q = self.q_measured.copy()
        """The latest joint_states sample (rad), stamped :attr:`time_s`."""
        self.dq = np.zeros(7)
        """Its velocity (rad/s)."""
        self.time_s = 0.0
        """When the sample was taken (s, world time)."""

    def step(self, q_true: np.ndarray, dq_true: np.ndarray, normals: np.ndarray, time_s: float) -> None:
        """Read the simulator's ``q_true``, ``dq_true`` at world time ``time_s`` (s) with 7 standard
        normals for the position noise, then take a sample if one is due."""
        if self.config.measured:
            noise = self._noise
            noise[:] = normals
            noise *= self.config.position_noise_rad
            encoder_step(q_true, noise, self._resolution, self._beta, self._dt, self.q_measured, self.dq_measured)
        else:
            self.q_measured, self.dq_measured = q_true, dq_true
        self._sample_acc += self._sample_per_step
        if self._sample_acc >= 1.0 - 1e-9:
            self._sample_acc -= 1.0
            self.sample(time_s)

    def sample(self, time_s: float) -> None:
        """Take a joint_states sample of the readings at world time ``time_s`` (s)."""
        self.q, self.dq = self.q_measured.copy(), self.dq_measured.copy()
        self.time_s = time_s

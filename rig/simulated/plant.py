"""Kinematic plant for the simulated rig: the follower pose from the virtual servo's shaft.

The follower is where the target motion puts it for the *effective* driver angle:

- backlash: a dead band of `backlash_deg` (total width, in driver angle) between the servo
  shaft and the driver, so turning forward the driver trails the shaft by half the band and
  turning back it trails the other way — the hysteresis a loose horn or a clearance gives;
- compliance: a torsional spring between shaft and driver (`compliance_deg_per_nm`) under the
  mechanism's friction torque (`friction_nm`, Coulomb, smoothed near zero speed), which also
  loads the servo so its current is not just the idle current;
- `phase_offset_deg`: the shaft angle at which the mechanism is at motion t = 0 (a printed
  rig is never assembled at servo zero; the rig calibration has to find it).

The dead band is advanced inside the virtual bus's physics step (the load function is called
there every 1 ms), so it follows the real shaft history, not only the sampled one.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from synth.mechanism_io import follower_poses, mechanism_motion


@dataclass
class PlantConfig:
    backlash_deg: float = 0.0
    compliance_deg_per_nm: float = 0.0
    friction_nm: float = 0.05
    phase_offset_deg: float = 25.0
    direction: int = 1  # +1: motion t grows with the shaft angle


class KinematicPlant:
    """Follower pose as a function of the (virtual) servo shaft angle."""

    def __init__(self, mech: dict[str, Any], config: PlantConfig | None = None) -> None:
        self.mech = mech
        self.config = config or PlantConfig()
        self.motion = mechanism_motion(mech)
        self._half = 0.5 * math.radians(self.config.backlash_deg)
        self._phi: float | None = None  # driver angle in shaft terms (after the dead band)
        self._torque = 0.0
        self._lock = threading.Lock()
        self._bus: Any = None
        self._id = 1

    # -- coupling to the virtual bus -------------------------------------------------------

    def attach(self, bus: Any, dxl_id: int = 1) -> None:
        """Make the plant the servo's load (friction) and dead-band integrator."""
        self._bus, self._id = bus, dxl_id
        with self._lock:
            self._phi = None
        bus.set_load_function(dxl_id, self._load)

    def _load(self, theta: float, omega: float) -> float:
        # Runs in the bus thread at every physics step: keep it cheap.
        with self._lock:
            self._step(theta)
        # Coulomb friction opposing the motion, smoothed over ±0.05 rad/s so that the
        # servo's integrator does not chatter at rest.
        tau = -self.config.friction_nm * math.tanh(omega / 0.05)
        self._torque = tau
        return tau

    def _step(self, theta: float) -> None:
        if self._phi is None:
            self._phi = theta
        d = theta - self._phi
        if d > self._half:
            self._phi = theta - self._half
        elif d < -self._half:
            self._phi = theta + self._half

    # -- state -----------------------------------------------------------------------------

    def shaft_now(self) -> tuple[float, float]:
        """(time.monotonic(), shaft angle) taken together under the bus lock, so the time
        is the instant the physics was advanced to even when the CPU is busy."""
        bus = self._bus
        with bus._lock:  # the bus's own lock: no packet is handled in between
            now = time.monotonic()
            s = bus.servo(self._id)
            s.advance_to(now, bus.faults)
            return now, s.shaft_angle_now()

    def driver_angle(self, theta: float | None = None) -> float:
        """Effective driver angle (shaft terms, rad): dead band, then spring deflection."""
        if theta is None:
            theta = self.shaft_now()[1]
        with self._lock:
            self._step(theta)
            phi = self._phi
        assert phi is not None
        # The friction torque winds the spring against the motion: the driver lags.
        deflect = math.radians(self.config.compliance_deg_per_nm) * self._torque
        return phi + deflect

    def motion_time(self, driver_angle: float) -> float:
        c = self.config
        return c.direction * (driver_angle - math.radians(c.phase_offset_deg)) / (2 * math.pi)

    def follower_pose(self, driver_angle: float | None = None) -> tuple[np.ndarray, float]:
        """(M2, effective driver angle) of the follower now (or at a given driver angle)."""
        phi = self.driver_angle() if driver_angle is None else driver_angle
        m2 = follower_poses(self.mech, np.array([self.motion_time(phi)]), self.motion)[0]
        return m2, phi

    def sample(self) -> tuple[float, np.ndarray, float]:
        """(time, M2, effective driver angle) at one instant: what a camera exposes."""
        now, theta = self.shaft_now()
        m2, phi = self.follower_pose(self.driver_angle(theta))
        return now, m2, phi

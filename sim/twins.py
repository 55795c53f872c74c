"""Simulated twins of the station's devices, implementing the ``drivers/`` interfaces.

They behave like the hardware where it matters to the controller: motion takes time on the
simulated clock, the turntable returns to a commanded angle only within its repeatability,
cameras add sensor noise, and any command can be made to time out or fail (``sim.faults``).
"""

from __future__ import annotations

import numpy as np

from drivers.interfaces import (
    Camera,
    CameraIntrinsics,
    DeviceFault,
    DeviceState,
    DeviceTimeout,
    Frame,
    OperatorHandoff,
    SafetyViolation,
    StereoCamera,
    Turntable,
    TurntableStatus,
)
from sim.faults import FaultPlan
from sim.render.camera import PinholeCamera
from sim.world import SimConfigError, SimWorld, rot_z

TWO_PI = 2.0 * np.pi


def trapezoid_duration(distance: float, max_speed: float, max_accel: float) -> float:
    """Time to travel ``distance`` from rest to rest under speed and acceleration limits."""
    d = abs(distance)
    if d < max_speed**2 / max_accel:
        return 2.0 * np.sqrt(d / max_accel)
    return d / max_speed + max_speed / max_accel


class _SimLifecycle:
    """Connect/close of a simulated device: nothing to open but the state it reports."""

    _state = DeviceState.DISCONNECTED

    def _open(self):
        self._state = DeviceState.READY

    def _close(self):
        self._state = DeviceState.DISCONNECTED

    def state(self) -> DeviceState:
        return self._state


class SimTurntable(_SimLifecycle, Turntable):
    """A stepper turntable: reports the commanded angle; the plate lands within ±repeatability."""

    def __init__(
        self,
        name: str,
        world: SimWorld,
        site: str,
        *,
        max_speed: float = 1.0,
        max_accel: float = 2.0,
        settle_time: float = 0.3,
        repeatability_deg: float = 0.1,
        ticks_per_rev: int = 24000,
        rng: np.random.Generator | None = None,
        faults: FaultPlan | None = None,
    ):
        super().__init__(name)
        if max_speed <= 0 or max_accel <= 0:
            raise SimConfigError(f"{name}: max_speed and max_accel must be positive")
        if ticks_per_rev <= 0:
            raise SimConfigError(f"{name}: ticks_per_rev must be positive, got {ticks_per_rev}")
        self.world, self.site = world, site
        self.max_speed, self.max_accel, self.settle_time = max_speed, max_accel, settle_time
        self.repeatability = np.deg2rad(repeatability_deg)
        self.ticks_per_rev = int(ticks_per_rev)
        # Noise is a function of (device seed, target), not of how many moves came before, so a
        # station process that was killed and restarted sees the same plate poses again.
        self._seed = int((rng or np.random.default_rng(0)).integers(2**62))
        self.faults = faults or FaultPlan()
        self._ticks = 0
        self.moves = 0

    def _encoder_angle(self) -> float:
        # modulo in ticks first: the same stop reached after other turns gives the same bits
        return float((self._ticks % self.ticks_per_rev) / self.ticks_per_rev * TWO_PI)

    def rotate_to(self, angle: float, timeout: float = 30.0) -> float:
        self._require_connected()
        if not np.isfinite(angle):
            raise ValueError(f"{self.name}: target angle must be finite, got {angle}")
        current = self._encoder_angle()
        delta = (float(angle) - current + np.pi) % TWO_PI - np.pi  # shortest way round
        return self.rotate_by(delta, timeout)

    def rotate_by(self, delta: float, timeout: float = 30.0) -> float:
        self._require_connected()
        if not np.isfinite(delta):
            raise ValueError(f"{self.name}: rotation must be finite, got {delta}")
        if self._state == DeviceState.ESTOPPED:
            raise SafetyViolation(self.name, "e-stopped: reset before moving")
        self._check_interlocks("rotate")
        self.faults.check(self.name, "rotate", timeout)
        duration = trapezoid_duration(delta, self.max_speed, self.max_accel) + self.settle_time
        if duration > timeout:
            raise DeviceTimeout(
                self.name,
                f"move of {np.rad2deg(delta):.1f}° needs {duration:.1f} s "
                f"> timeout {timeout:.1f} s",
            )
        self._ticks += int(round(delta / TWO_PI * self.ticks_per_rev))
        self.world.clock.advance(duration)
        target = int(self._ticks % self.ticks_per_rev)
        landing = np.random.default_rng((self._seed, target))
        error = float(
            np.clip(
                landing.normal(0.0, self.repeatability / 3.0),
                -self.repeatability,
                self.repeatability,
            )
        )
        self.world.set_turntable_angle(self.site, self._encoder_angle() + error)
        self.moves += 1
        return self._encoder_angle()

    def home(self) -> None:
        """Declare the present plate position zero (like a 'set home' command)."""
        self._require_connected()
        self._ticks = 0
        self.world.set_turntable_angle(self.site, 0.0)

    def status(self) -> TurntableStatus:
        self._require_connected()
        return TurntableStatus(self._encoder_angle(), False, self._state)

    def stop(self) -> None:
        self._state = DeviceState.ESTOPPED if self.connected else self._state

    def reset(self) -> None:
        self._require_connected()
        self._state = DeviceState.READY


class SimCamera(_SimLifecycle, Camera):
    """One eye: renders the world from its (true, uncalibrated) mount pose."""

    readout_time = 1.0 / 30.0

    def __init__(
        self,
        name: str,
        world: SimWorld,
        site: str,
        intrinsics: CameraIntrinsics,
        T_world_cam: np.ndarray,
        *,
        exposure: float = 0.01,
        rng: np.random.Generator | None = None,
        faults: FaultPlan | None = None,
    ):
        super().__init__(name)
        self.world, self.site = world, site
        self._intrinsics = intrinsics
        self.camera = PinholeCamera(intrinsics, T_world_cam)
        world.check_camera_view(name, self.camera, site)
        self.exposure = float(exposure)
        self.nominal_exposure = float(exposure)
        # Sensor noise is drawn from (device seed, plate angle), not from a stream that counts
        # earlier captures: a restarted process re-capturing a stop gets the same image.
        self._seed = int((rng or np.random.default_rng(0)).integers(2**62))
        self.faults = faults or FaultPlan()
        self.frames_taken = 0

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def set_exposure(self, exposure_s: float) -> None:
        self._require_connected()
        if not (0 < exposure_s <= 1.0):
            raise ValueError(f"{self.name}: exposure must be in (0, 1] s, got {exposure_s}")
        self.exposure = float(exposure_s)

    def capture(self, timeout: float = 5.0) -> Frame:
        self._require_connected()
        self.faults.check(self.name, "capture", timeout)
        return self._render_frame()

    def _render_frame(self) -> Frame:
        frame = self._expose()
        frame.timestamp = self.world.clock.advance(self.exposure + self.readout_time)
        return frame

    def _noise_rng(self) -> np.random.Generator:
        plate_urad = int(round(self.world.sites[self.site].angle * 1e6))
        exposure_us = int(round(self.exposure * 1e6))
        return np.random.default_rng((self._seed, plate_urad, exposure_us))

    def _expose(self) -> Frame:
        """Render what the eye sees now; the caller advances the clock."""
        result = self.world.render(
            self.site, self.name, self.camera, self.exposure / self.nominal_exposure,
            self._noise_rng(),
        )
        self.frames_taken += 1
        return Frame(
            result.rgb,
            self.world.clock.now(),
            self.name,
            self._intrinsics,
            self.exposure,
            {"frame_index": self.frames_taken},
        )


class SimStereoCamera(_SimLifecycle, StereoCamera):
    """A ZED 2: two eyes exposed together, right eye at +baseline along the left eye's x axis."""

    def __init__(
        self, name: str, left: SimCamera, right: SimCamera, faults: FaultPlan | None = None
    ):
        super().__init__(name)
        self.left, self.right = left, right
        self.faults = faults or FaultPlan()
        self._T_left_right = np.linalg.inv(left.camera.T_world_cam) @ right.camera.T_world_cam

    def _open(self):
        self.left.connect()
        self.right.connect()
        super()._open()

    def _close(self):
        self.left.close()
        self.right.close()
        super()._close()

    @property
    def eyes(self) -> tuple[str, str]:
        return self.left.name, self.right.name

    @property
    def intrinsics(self) -> tuple[CameraIntrinsics, CameraIntrinsics]:
        return self.left.intrinsics, self.right.intrinsics

    @property
    def T_left_right(self) -> np.ndarray:
        """Factory stereo extrinsics (exact in simulation, as a factory file would give)."""
        return self._T_left_right.copy()

    def set_exposure(self, exposure_s: float) -> None:
        self.left.set_exposure(exposure_s)
        self.right.set_exposure(exposure_s)

    def capture(self, timeout: float = 5.0) -> tuple[Frame, Frame]:
        self._require_connected()
        self.faults.check(self.name, "capture", timeout)
        lf, rf = self.left._expose(), self.right._expose()  # one shared exposure
        t = self.left.world.clock.advance(self.left.exposure + self.left.readout_time)
        lf.timestamp = rf.timestamp = t
        return lf, rf


class SimOperator(_SimLifecycle, OperatorHandoff):
    """The operator of the simulated station: carries the pot, clamps the hand-eye board.

    On the inspection plate the pot lands where a person would put it: off centre by up to
    ``offset_max`` and at any yaw, drawn from (device seed, site) — the same spot every time,
    so a station process restarted after a kill finds the pot where registration saw it.
    The pot goes back to the scan plate at its first placement there.
    """

    job_time_s = 30.0  # simulated time a person takes for one job

    def __init__(self, name: str, world: SimWorld, *, mount_board=None,
                 offset_max: float = 0.01, rng: np.random.Generator | None = None,
                 faults: FaultPlan | None = None):
        super().__init__(name)
        self.world = world
        self._mount = mount_board  # () -> a mount with .unmount(); None: this station has none
        self._board = None
        self.offset_max = float(offset_max)
        self._seed = int((rng or np.random.default_rng(0)).integers(2**62))
        self._placements = {world.plant_site: world.T_turntable_plant.copy()}
        self.faults = faults or FaultPlan()

    def placement(self, site: str) -> np.ndarray:
        """T_turntable_plant where this operator puts the pot on ``site``'s plate."""
        if site not in self._placements:
            rng = np.random.default_rng((self._seed, self.SITES.index(site)))
            r = self.offset_max * np.sqrt(rng.uniform())
            a = rng.uniform(0.0, TWO_PI)
            T = rot_z(rng.uniform(-np.pi, np.pi))
            T[:2, 3] = r * np.cos(a), r * np.sin(a)
            self._placements[site] = T
        return self._placements[site]

    def _job(self, job: str, timeout: float) -> None:
        self._require_connected()
        self._check_interlocks(job)
        self.faults.check(self.name, job, timeout)
        if self.job_time_s > timeout:
            raise DeviceTimeout(self.name, f"{job}: takes {self.job_time_s:.0f} s > timeout "
                                           f"{timeout:.1f} s")
        self.world.clock.advance(self.job_time_s)

    def place_plant(self, site: str, timeout: float = 600.0) -> bool:
        if site not in self.SITES or site not in self.world.sites:
            raise ValueError(f"{self.name}: no site {site!r}; sites are {', '.join(self.SITES)}")
        if self.world.plant_site == site:
            self._require_connected()
            return False
        self._job("place_plant", timeout)
        self.world.move_plant(site, self.placement(site))
        return True

    def mount_board(self, timeout: float = 600.0) -> None:
        if self._mount is None:
            raise DeviceFault(self.name, "mount_board: this station has no calibration board")
        self._job("mount_board", timeout)
        if self._board is None:
            self._board = self._mount()

    def remove_board(self, timeout: float = 600.0) -> None:
        self._job("remove_board", timeout)
        if self._board is not None:
            self._board.unmount()
            self._board = None

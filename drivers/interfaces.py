"""Device interfaces: everything the controller will ever see of the station.

Simulated twins (``sim/twins.py``) and real drivers implement these same classes, so the
controller cannot tell them apart.  Units are SI (metres, radians, seconds) everywhere;
drivers convert to ticks, degrees or millimetres at their own edge.

Every device is context-managed (``with dev: ...`` connects and closes) and every command
returns when done or raises a typed :class:`DeviceError` within its timeout.
"""

from __future__ import annotations

import abc
import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


class DeviceError(RuntimeError):
    """Base of every error a device raises; ``device`` names which one."""

    def __init__(self, device: str, message: str):
        super().__init__(f"{device}: {message}")
        self.device = device
        self.message = message


class DeviceTimeout(DeviceError):
    """The device did not answer or finish within its timeout."""


class DeviceFault(DeviceError):
    """The device answered with an error, or with something we could not parse."""


class NotConnected(DeviceError):
    """A command was sent to a device that is not connected."""


class SafetyViolation(DeviceError):
    """A command was refused before it left the driver: it would break a limit or an interlock."""


class ContactDetected(DeviceError):
    """The arm touched something it was not allowed to touch; motion was stopped."""

    def __init__(self, device: str, message: str, contacts: list[Contact] | None = None):
        super().__init__(device, message)
        self.contacts = list(contacts or [])


# --------------------------------------------------------------------------------------
# Value types
# --------------------------------------------------------------------------------------


class DeviceState(str, enum.Enum):
    DISCONNECTED = "disconnected"
    READY = "ready"
    BUSY = "busy"
    FAULT = "fault"
    ESTOPPED = "estopped"


@dataclass(frozen=True)
class CameraIntrinsics:
    """OpenCV pinhole model: ``K`` (3×3) and distortion ``(k1, k2, p1, p2, k3)``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got {self.width}×{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if len(self.dist) != 5:
            raise ValueError(
                f"distortion needs 5 coefficients (k1 k2 p1 p2 k3), got {len(self.dist)}"
            )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same lens at another resolution (what a camera mode change does)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.dist
        )


@dataclass
class Frame:
    """One captured image with what the device knew when it took it."""

    image: np.ndarray  # H×W×3 uint8, RGB
    timestamp: float  # seconds, device clock
    camera: str  # device name
    intrinsics: CameraIntrinsics
    exposure_s: float
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TurntableStatus:
    angle: float  # radians, encoder readback, in [0, 2π)
    moving: bool
    state: DeviceState


@dataclass(frozen=True)
class Contact:
    """Something the arm touches: which of its links, which object, how deep (metres)."""

    link: str
    obj: str
    depth: float
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ArmStatus:
    q: np.ndarray  # joint angles, URDF kinematic order, radians
    moving: bool
    state: DeviceState
    contacts: tuple[Contact, ...] = ()


@dataclass(frozen=True)
class JointLimits:
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray  # rad/s
    acceleration: np.ndarray  # rad/s², the limits this station is configured to use


@dataclass
class JointTrajectory:
    """Timed joint waypoints in URDF kinematic order; times start at 0 and increase."""

    times: np.ndarray  # (N,)
    positions: np.ndarray  # (N, dof)

    def __post_init__(self):
        self.times = np.asarray(self.times, dtype=np.float64)
        self.positions = np.atleast_2d(np.asarray(self.positions, dtype=np.float64))
        if self.times.ndim != 1 or len(self.times) != len(self.positions):
            raise ValueError("trajectory needs one time per waypoint")
        if len(self.times) < 2:
            raise ValueError("trajectory needs at least two waypoints")
        if abs(self.times[0]) > 1e-12 or np.any(np.diff(self.times) <= 0):
            raise ValueError("trajectory times must start at 0 and strictly increase")
        if not np.all(np.isfinite(self.positions)):
            raise ValueError("trajectory positions must be finite")


# --------------------------------------------------------------------------------------
# Devices
# --------------------------------------------------------------------------------------


class Device(abc.ABC):
    """Connect/close lifecycle shared by every device."""

    def __init__(self, name: str):
        self.name = name
        self._connected = False
        self._interlocks: list[Callable[[], str | None]] = []

    def add_interlock(self, check: Callable[[], str | None]) -> None:
        """Register a guard consulted before any motion command leaves the driver.

        ``check`` returns None when motion is permitted, else the reason it is not; a
        refused command raises :class:`SafetyViolation` and nothing moves.
        """
        self._interlocks.append(check)

    def clear_interlocks(self) -> None:
        self._interlocks.clear()

    def _check_interlocks(self, command: str) -> None:
        for check in self._interlocks:
            reason = check()
            if reason:
                raise SafetyViolation(self.name, f"{command} refused by interlock: {reason}")

    def connect(self) -> None:
        self._open()
        self._connected = True

    def close(self) -> None:
        if self._connected:
            try:
                self._close()
            finally:
                self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnected(self.name, "not connected; use `with device:` or call connect()")

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def state(self) -> DeviceState: ...


class Turntable(Device):
    """A rotary stage; angles in radians, counter-clockwise seen from above."""

    @abc.abstractmethod
    def rotate_to(self, angle: float, timeout: float = 30.0) -> float:
        """Turn to an absolute angle; return the encoder angle when settled."""

    @abc.abstractmethod
    def rotate_by(self, delta: float, timeout: float = 30.0) -> float:
        """Turn by a relative angle; return the encoder angle when settled."""

    @abc.abstractmethod
    def status(self) -> TurntableStatus: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop at once (e-stop path); must not raise on a healthy link."""


class Camera(Device):
    """A single image source with fixed intrinsics for its current mode."""

    @property
    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics: ...

    @abc.abstractmethod
    def capture(self, timeout: float = 5.0) -> Frame: ...

    @abc.abstractmethod
    def set_exposure(self, exposure_s: float) -> None: ...


class StereoCamera(Device):
    """Two eyes captured together; ``T_left_right`` is the right eye's pose in the left's frame."""

    @property
    @abc.abstractmethod
    def eyes(self) -> tuple[str, str]:
        """Names of the left and right eye, used as camera names in frames."""

    @property
    @abc.abstractmethod
    def intrinsics(self) -> tuple[CameraIntrinsics, CameraIntrinsics]: ...

    @property
    @abc.abstractmethod
    def T_left_right(self) -> np.ndarray: ...

    @abc.abstractmethod
    def capture(self, timeout: float = 5.0) -> tuple[Frame, Frame]: ...

    @abc.abstractmethod
    def set_exposure(self, exposure_s: float) -> None: ...


class Arm(Device):
    """A joint-space arm; positions in URDF kinematic order, radians.

    ``execute`` checks the whole trajectory against joint, velocity and workspace limits
    before anything moves (raising :class:`SafetyViolation`), and stops with
    :class:`ContactDetected` on contact that is not allowed.
    """

    @property
    @abc.abstractmethod
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    @abc.abstractmethod
    def limits(self) -> JointLimits: ...

    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray: ...

    @abc.abstractmethod
    def execute(
        self,
        trajectory: JointTrajectory,
        allowed_contacts: tuple[str, ...] = (),
        timeout: float | None = None,
    ) -> ArmStatus: ...

    @abc.abstractmethod
    def status(self) -> ArmStatus: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop at once (e-stop path)."""


class InspectionTool(Device):
    """The ring tool on the flange: passive, but it reports what it touches."""

    @abc.abstractmethod
    def tcp(self) -> np.ndarray:
        """The tool centre point's pose in the flange frame (4×4)."""

    @abc.abstractmethod
    def contacts(self) -> tuple[Contact, ...]: ...


class OperatorHandoff(Device):
    """The station's jobs a person does: carry the pot between the scan and the inspection
    turntable, clamp the hand-eye board on the flange and take it off again.

    A real station asks the operator at a console and waits for the confirmation; the
    simulated one changes its world.  Each command returns once the job is done (confirmed) or
    raises a typed error; motion interlocks apply (the arm parked, the plates still), because
    somebody's hands are in the cell.
    """

    SITES = ("scan", "inspection")

    @abc.abstractmethod
    def place_plant(self, site: str, timeout: float = 600.0) -> bool:
        """Have the pot stand on ``site``'s turntable; True if it had to be carried there.

        A pot already standing there is left untouched: a registration depends on it.
        """

    @abc.abstractmethod
    def mount_board(self, timeout: float = 600.0) -> None:
        """Clamp the hand-eye calibration board on the flange (the arm parked)."""

    @abc.abstractmethod
    def remove_board(self, timeout: float = 600.0) -> None:
        """Take the board off the flange again (before any leaf is touched)."""

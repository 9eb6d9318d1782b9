"""The live path to a real robot (section IV-A) and its emulator.

* :mod:`~fishlab.hardware.vision` — the red/blue marker tracker (OpenCV);
* :mod:`~fishlab.hardware.camera` — frame sources: video devices and files, the synthetic camera;
* :mod:`~fishlab.hardware.link` — the radio frame (protocol v2: COBS, CRC, session epoch, status
  and limits frames, the authenticated mode's MAC; v1 still decoded), its decoders, the port,
  the session's start (``RobotLink.handshake``) and what the status frames say
  (``StatusMonitor``), link keys;
* :mod:`~fishlab.hardware.firmware` — the robot's firmware core (``firmware/``, C through ctypes)
  and its Python specification;
* :mod:`~fishlab.hardware.emulator` — a virtual robot behind a pseudo-terminal;
* :mod:`~fishlab.hardware.live` — a live session: camera, tracker, observer, controller, link.

May import: the core, :mod:`fishlab.scaling`, :mod:`fishlab.identification` (the observer) and
:mod:`fishlab.control`. Never :mod:`fishlab.experiment` or :mod:`fishlab.viz`: a session's
view is passed in (``Session(view=...)``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: The public names of the hardware path, each at its home module (loaded on first use: importing
#: ``fishlab.hardware`` does not load OpenCV, the serial port or the firmware library).
_HOMES = {
    "CameraCalibration": "fishlab.calibration",
    "Pose": "fishlab.calibration",
    "MarkerTracker": "fishlab.hardware.vision",
    "Command": "fishlab.hardware.link",
    "encode_command": "fishlab.hardware.link",
    "FrameDecoder": "fishlab.hardware.link",
    "RobotLink": "fishlab.hardware.link",
    "FirmwareCore": "fishlab.hardware.firmware",
    "RobotEmulator": "fishlab.hardware.emulator",
    "SyntheticCamera": "fishlab.hardware.camera",
    "VideoCamera": "fishlab.hardware.camera",
    "Session": "fishlab.hardware.live",
}
__all__ = [
    "CameraCalibration", "Pose", "MarkerTracker", "Command", "encode_command", "FrameDecoder", "RobotLink",
    "FirmwareCore", "RobotEmulator", "SyntheticCamera", "VideoCamera", "Session",
]  # fmt: skip

if TYPE_CHECKING:  # what type checkers and documentation tools see
    from fishlab.calibration import CameraCalibration, Pose
    from fishlab.hardware.camera import SyntheticCamera, VideoCamera
    from fishlab.hardware.emulator import RobotEmulator
    from fishlab.hardware.firmware import FirmwareCore
    from fishlab.hardware.link import Command, FrameDecoder, RobotLink, encode_command
    from fishlab.hardware.live import Session
    from fishlab.hardware.vision import MarkerTracker


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'fishlab.hardware' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)

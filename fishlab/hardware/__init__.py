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

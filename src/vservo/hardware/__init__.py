"""The real robot link: Movemaster protocol, serial driver, safety layer, emulator, capture.

Dependencies point one way inside this package::

    protocol  (pure: command text, reply parsing, units and sign conventions)
    safety    (pure: joint-limit, path and speed checks before anything is sent)
    execution (pure: the drive unit's speed levels, move durations, plan -> commands)
    driver    (pyserial; uses the three above)
    emulator  (threads + sockets; uses protocol and execution)
    capture   (OpenCV camera / video / image-folder capture)
    experiment (vservo run: the controllers of vservo.control through the driver)

Nothing here opens a port, a socket or a camera at import time. See ``docs/robot-link.md``.
"""

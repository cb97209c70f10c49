"""Hardware-in-the-loop without hardware: the real ``kobot`` backend driving a simulated robot.

Robot 0 of a :class:`~sim_hal.swarm.Swarm` is wired to an emulated microcontroller
(:class:`~hal.kobot.mcu_emulator.McuEmulator` on a pty, speaking protocol v1, or with
``mcu="firmware"`` the compiled firmware core, :class:`~sim_hal.hil.firmware.FirmwareMcu`) and an emulated
camera (a :class:`~hal.kobot.camera.FrameSource` rendering the ArUco markers it faces with
:class:`~sim_hal.camera_render.PinholeRenderer`).  The unchanged kobot backend opens the pty
as its serial port and reads the frames, so its serial code, detector, calibration, odometry
and kinematics all run; robot 0's controller sees only what they make of it.  The other robots
are plain simulated peers.

What the emulated hardware reports:

- floor IR: the sim's calibrated values turned back into raw counts that the backend's
  calibration (per-sensor floor and bright values below) maps onto them again;
- encoders: cumulative ticks of the wheel motion that the world's odometry registered, so the
  backend's dead reckoning reproduces the sim's, odometry noise included (with noise 0 it is
  the true motion); counts start near the int32 limit so the wrap happens early in a run;
- range-and-bearing: the sim's proximity readings in whole millimetres;
- motors: the wheel speeds the emulator applies become robot 0's MotionCommand for the tick.

Lock-step: the simulated world advances one tick per controller tick.  Before each read the
driver waits until the link holds a report of the current world state and the camera thread
has detected a frame rendered from the current pose; after each drive it waits until the
emulator applies the new wheel speeds.  Meanwhile the emulator keeps streaming the current
state every ``report_period`` and the link keeps its 50 ms keepalive, so nothing goes stale
however long a tick takes; a tick costs about 8 ms of wall time on a 2-core machine.
"""

from sim_hal.hil.cli import main
from sim_hal.hil.devices import SimCamera, SimRobot, kobot_settings
from sim_hal.hil.run import HilRun

__all__ = ["HilRun", "SimCamera", "SimRobot", "kobot_settings", "main"]

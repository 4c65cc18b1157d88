"""cotrans simulation back-ends: the paper's DC-motor study, a kinematic closed loop, and (later) the
PyBullet emulator that serves the hardware's own protocols."""

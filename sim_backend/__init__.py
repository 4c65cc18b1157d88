"""cotrans simulation back-ends: the PyBullet emulator that serves the hardware's own protocols, the
world it runs (plant, hand, scenarios), the experiments run on it (lockstep, full stack, demo, fault
and robustness matrices, soak), a kinematic closed loop, and the paper's DC-motor study."""

"""cotrans simulation back-ends, one job per sub-package, each importing only those below it:

* :mod:`sim_backend.world`: the world the cell runs — the PyBullet arm and its plant (servo, elastic
  joints, encoders, sensor), the person's hand, the scenarios, a kinematic closed loop, the ground truth;
* :mod:`sim_backend.devices`: the emulated devices that serve the hardware's own protocols on that
  world (Net F/T, ROS master, Sawyer node), the fault links between them, and the cell process;
* :mod:`sim_backend.experiments`: what is run on the cell — lockstep, the full stack as processes, the
  demo, the fault and robustness matrices, the soak, the plant's measured response, their results;
* :mod:`sim_backend.paper`: the paper's §6 DC-motor study and its figures."""

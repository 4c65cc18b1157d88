"""The world the emulated cell runs: the PyBullet arm (:mod:`.physics`) and its plant (:mod:`.plant`,
profiles in ``plants/``), the person's hand (:mod:`.hand`), the scenarios (:mod:`.scenario`, ``scenarios/``),
a kinematic closed loop without physics (:mod:`.kinematic`) and the ground truth a run records
(:mod:`.truth`). It imports neither the device emulators nor the experiments."""

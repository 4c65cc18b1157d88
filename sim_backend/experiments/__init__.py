"""The experiments run on the emulated cell: lockstep (:mod:`.lockstep`, controller in-process), the full
stack as processes (:mod:`.stack`, started with :mod:`.launch`), the demo (:mod:`.demo`), the fault
matrix (:mod:`.fault_matrix`), the robustness matrix (:mod:`.robustness`), the soak (:mod:`.soak`), the
plant's measured step and frequency response (:mod:`.plant_response`), and a run's results
(:mod:`.results`)."""

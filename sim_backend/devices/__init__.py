"""The emulated devices, serving the hardware's own protocols on the world: the Net F/T (:mod:`.netft`,
RDT and ``/netftapi2.xml``), the ROS master (:mod:`.ros_master`) and the Sawyer node
(:mod:`.intera_robot`), the fault links between them and their peers (:mod:`.faults`), and the cell
process that runs them all on one world (:mod:`.emulator`, ``cotrans emulate``). They never import the
experiments."""

"""Whole-stack runs across processes: the pipeline, stops, the soak, the fault matrix, the network
namespaces, ROS 1 interop, the Zenoh ACL and topologies, the listeners' binds."""

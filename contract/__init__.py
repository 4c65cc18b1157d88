"""cotrans's shared contract, the bottom layer every other package builds on: the robot's description
(joint names, limits, the URDF; no Pinocchio), settings and their errors, and the wire contract (CDR
types, the Zenoh key space and sessions, the stop vocabulary both processes speak), with the
measurement and scheduling helpers every process uses. It imports nothing of the project's.
``docs/architecture.md`` is the map.
"""

"""Tests of sim_backend/devices/: the emulated cell as a process, fault injection, the robot's loop delay."""

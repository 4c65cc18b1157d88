"""Tests of sim_backend/paper/: the paper's §6 DC-motor study."""

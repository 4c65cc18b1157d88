"""Tests of sim_backend/world/: the PyBullet plant, the hand, the sensor model, the scenarios."""

"""Tests of sim_backend/, one folder per sub-package: world, devices, experiments, paper."""

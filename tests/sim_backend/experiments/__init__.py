"""Tests of sim_backend/experiments/: the paper's experiments, the ride's figures, the robustness matrix."""

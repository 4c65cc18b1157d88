"""Tests of controller/: the law against its oracle, the core in closed loop, the safety layer, the loop's shell."""

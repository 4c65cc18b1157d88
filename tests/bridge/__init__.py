"""Tests of bridge/: the daemon's hot path and watchdogs, the doctor, identify, the live view."""

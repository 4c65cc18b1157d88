"""Tests of drivers/: what both drivers share (sequence tracking); one folder per driver."""

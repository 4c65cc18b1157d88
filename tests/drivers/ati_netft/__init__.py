"""Tests of drivers/ati_netft/: the RDT codec, the client and its receive modes, the calibration."""

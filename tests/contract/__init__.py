"""Tests of contract/: the wire formats, the stop registry, the status reports, the per-robot ACL."""

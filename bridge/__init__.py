"""cotrans bridge: the daemon that joins the hardware drivers to Zenoh, and the ``cotrans`` command line.

The daemon itself (watchdogs, Zenoh I/O, health) is built in a later issue; today the package holds the
command line, which already runs the paper reproduction and checks controller profiles.
"""

"""Tests of drivers/intera_udp/: the ROS 1 wire, the node, the Sawyer link and its servers' bounds."""

"""What the tests share, imported by name (``from tests.support.waiting import until``): waiting for a
condition, an in-process cell, network namespaces, scenario runs, a Zenoh probe run as a script, the numpy
oracles of the law (``tests.support.oracle``), the ROS 1 peers, and the shipped settings record."""

"""cotrans bridge: the wire contract (CDR types, the Zenoh key space and sessions), the daemon that
joins the hardware drivers to Zenoh with its watchdogs, the monitoring tools, and the ``cotrans``
command line. ``docs/architecture.md`` is the map.
"""

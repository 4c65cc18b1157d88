"""Hardware drivers that speak the devices' own wire protocols: ``ati_netft`` (RDT over UDP) and
``intera_udp`` (ROS 1 spoken natively to a Sawyer). Codecs are pure; transports own the sockets."""

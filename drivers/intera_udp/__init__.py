"""Sawyer / Intera driver: ROS 1 (XML-RPC, TCPROS, UDPROS) spoken natively, message codecs and the
Sawyer link. Its contents arrive with the Intera issue; the package exists so the layout is fixed now."""

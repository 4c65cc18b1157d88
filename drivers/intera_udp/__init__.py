"""Sawyer / Intera driver: ROS 1 spoken natively, no ROS install needed.

* :mod:`.ros1_msgs` — message codecs and md5 sums (JointState, JointCommand, std_msgs, robot state);
* :mod:`.tcpros`, :mod:`.udpros` — connection headers, framing, datagrams (pure);
* :mod:`.xmlrpc_http`, :mod:`.master` — XML-RPC server and the Master API client;
* :mod:`.node`, :mod:`.publisher`, :mod:`.subscriber` — a ROS 1 node over TCPROS and UDPROS;
* :mod:`.sawyer` — the Sawyer link: joint states, robot state, enable/stop, joint commands.
"""

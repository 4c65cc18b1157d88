"""A rospy peer for the interop tests, run with Debian's /usr/bin/python3 (where rospy lives).

Modes (argv[1]):
  pub_joint_states SECONDS   publish sensor_msgs/JointState (9 names, like a Sawyer) at 50 Hz
  echo_float64 TOPIC         print each std_msgs/Float64 on TOPIC as "data <value>", exit after 1
  sub_wrong_type TOPIC       subscribe TOPIC as std_msgs/Float64 (a type the publisher does not have)
"""
import sys
import time

import rospy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

mode = sys.argv[1]
rospy.init_node("rospy_peer", anonymous=True, disable_signals=True)
if mode == "pub_joint_states":
    pub = rospy.Publisher("/peer/joint_states", JointState, queue_size=10)
    names = ["head_pan"] + [f"right_j{i}" for i in range(7)] + ["torso_t0"]
    end = time.time() + float(sys.argv[2])
    seq = 0
    while time.time() < end and not rospy.is_shutdown():
        msg = JointState(name=names, position=[0.01 * i for i in range(9)], velocity=[0.0] * 9, effort=[0.0] * 9)
        msg.header.seq = seq
        msg.header.stamp = rospy.Time.now()
        pub.publish(msg)
        seq += 1
        time.sleep(0.02)
elif mode == "echo_float64":
    msg = rospy.wait_for_message(sys.argv[2], Float64, timeout=10)
    print(f"data {msg.data}", flush=True)
elif mode == "sub_wrong_type":
    rospy.Subscriber(sys.argv[2], Float64, lambda m: None)
    time.sleep(3)
rospy.signal_shutdown("done")

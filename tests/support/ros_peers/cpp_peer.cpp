#include <ros/ros.h>
#include <sensor_msgs/JointState.h>
#include <std_msgs/Float64.h>
#include <cstdio>
// Publishes sensor_msgs/JointState on /cpp/joint_states at 100 Hz and subscribes /cpp/cmd over UDPROS,
// printing "cmd <value>" for each message it gets (flushed), so a test can read it.
void on_cmd(const std_msgs::Float64::ConstPtr& m) { std::printf("cmd %.6f\n", m->data); std::fflush(stdout); }
int main(int argc, char** argv) {
  ros::init(argc, argv, "cpp_peer");
  ros::NodeHandle nh;
  ros::Publisher pub = nh.advertise<sensor_msgs::JointState>("/cpp/joint_states", 10);
  ros::Subscriber sub = nh.subscribe("/cpp/cmd", 10, on_cmd, ros::TransportHints().unreliable());
  ros::Rate rate(100);
  uint32_t seq = 0;
  while (ros::ok()) {
    sensor_msgs::JointState js;
    js.header.seq = seq++;
    js.header.stamp = ros::Time::now();
    for (int i = 0; i < 7; ++i) { js.name.push_back("right_j" + std::to_string(i)); js.position.push_back(0.1 * i); }
    pub.publish(js);
    ros::spinOnce();
    rate.sleep();
  }
  return 0;
}

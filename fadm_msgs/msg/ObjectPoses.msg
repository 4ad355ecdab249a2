# The poses of every object a pose source sees (or the simulator's ground truth).
std_msgs/Header header   # stamp: when the poses held; frame_id: the table frame
ObjectPose[] objects

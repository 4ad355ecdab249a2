std_msgs/Header header
ObjectState[] objects

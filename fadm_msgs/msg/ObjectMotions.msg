# Every object's commanded motion in one control cycle; a cell under none of them stops its
# wheel (or is pre-steered towards an object about to arrive).
std_msgs/Header header   # stamp: the poses' stamp the motions answer
ObjectMotion[] objects

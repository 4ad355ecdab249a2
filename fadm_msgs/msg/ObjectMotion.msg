# One object's commanded rigid motion: every cell under the object's footprint at this pose
# takes the velocity this motion has at the cell (the per-object, decentralised command).
uint32 id
float64 x       # m: the pose the motion is about, the estimate the controller used
float64 y       # m
float64 yaw     # rad
float64 vx      # m/s: the velocity of the object's centre
float64 vy      # m/s
float64 omega   # rad/s: the yaw rate
bool moving     # false: the cells under the object stop (no goal, or the object is lost)

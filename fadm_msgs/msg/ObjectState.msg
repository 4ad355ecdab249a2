# What the multi-object controller knows of one object.
uint8 WAITING = 0        # announced, waiting for the next slot of its route
uint8 MOVING = 1         # driven towards its goal
uint8 ARRIVED = 2        # at its destination (within the placement tolerance)
uint8 LOST = 3           # no pose for longer than pose_timeout: its cells stop, its slots stay held
uint8 UNANNOUNCED = 4    # seen by the pose source, never added: kept clear of

uint32 id
uint8 status
float64 x                # m: the last pose estimate
float64 y
float64 yaw              # rad
float64 goal_x           # m: the goal the law drives to now (a waypoint of the route)
float64 goal_y
float64 goal_yaw         # rad
float64 destination_x    # m: where the object is to go
float64 destination_y
float64 destination_yaw  # rad

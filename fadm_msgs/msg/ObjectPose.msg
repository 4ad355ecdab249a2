# One object's pose on the table, in the table frame (REP 103).
uint32 id      # the object's id, unique on the table while it is there
float64 x      # m
float64 y      # m
float64 yaw    # rad, in (-pi, pi]

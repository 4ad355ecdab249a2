"""FADM simulation: object mechanics under frictional contact, cell actuators, camera model, the sim node."""

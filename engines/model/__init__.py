"""Ground floor: robot description, kinematics, scenarios, trajectories, effects."""

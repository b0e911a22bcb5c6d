"""Truth: kinematic flight, JSBSim aircraft under our autopilot, their maneuvers."""

"""adaptive_ctrl: adaptive backstepping control of robot arms through actuator dynamics."""

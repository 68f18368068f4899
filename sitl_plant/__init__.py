"""SITL plant: quadrotor dynamics, sensors and the in-process closed loop."""

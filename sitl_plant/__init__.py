"""SITL plant: a simulated quadrotor that speaks MAVLink like a flight controller, its camera on Zenoh."""

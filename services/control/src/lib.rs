//! Heading and speed tracking at 10 Hz within the vehicle's actuator limits.

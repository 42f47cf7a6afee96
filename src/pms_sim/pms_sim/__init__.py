"""Model and time-stepping simulator of the Feedback 33-927 PMS DC servo (ROS-free)."""

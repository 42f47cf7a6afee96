"""Experiments, MCAP rosbag2 record and replay, and identification for the PMS servo."""

"""Velocity and position controller nodes for the PMS servo, and controller design."""

"""Perception: LaserScan cleaning and sectors, odometry EKF, people tracking."""

"""The single-agent speed-profile diffusion prior: smooth, feasible s(t) along a lane path.

A sample is a vehicle's progress s(t) along its reference path over 6.3 s (64 points at 0.1 s),
decoded exactly from the K velocity control points of a clamped cubic B-spline.

Modules (pure: no rclpy): ``representation`` (spline decode, bounds, conditioning, normaliser),
``data`` (seeded training profiles).
"""

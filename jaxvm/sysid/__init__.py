"""Differentiable system identification of vehicle-manipulator systems (issue 20, point 5)."""

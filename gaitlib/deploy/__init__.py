"""Deployment: the NumPy-only gait controller (``controller``) and continuous walking through it (``walking``).

Takes in: a ``controller.npz`` exported by ``gaitlib.models.export`` (or written by hand). Gives out: joint angles
and velocities in degrees at any (phase, incline, speed) in the trained range. Imports only NumPy (and pandas
for ``walking``), nothing else of ``gaitlib``, so a robot controller can vendor it as it is.
"""

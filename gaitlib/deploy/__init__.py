"""Deployment: the NumPy-only gait controller (``controller``), its personalization maths (``personal``),
continuous walking through it (``walking``) and the file it reads, on the writing side (``controller_files``).

Takes in: a ``controller.npz`` exported by ``gaitlib.models.export`` or ``gaitlib.baselines.export``, and optionally
a few strides of one person. Gives out: joint angles and velocities in degrees at any (phase, incline, speed) in the
trained range, for the population or for that person. Imports only NumPy (and pandas for ``walking``), nothing
else of ``gaitlib``, so a robot controller can vendor ``controller.py`` and ``personal.py`` as they are.
"""

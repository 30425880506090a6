"""Deployment: the NumPy-only gait controller (``controller``), its personalization maths (``personal``), the online
estimator of phase, phase rate, speed and incline with any controller as its measurement model (``estimator``, which
finds a lost gait again from its recent measurements with ``relock``),
continuous walking through it (``walking``) and the file it reads, on the writing side (``controller_files``).

Takes in: a ``controller.npz`` exported by ``gaitlib.models.export`` or ``gaitlib.baselines.export``, optionally a
few strides of one person, and for the estimator a stream of measured joint angles. Gives out: joint angles and
velocities in degrees at any (phase, incline, speed) in the trained range, for the population or for that person;
and, sample by sample, the estimated state of the walk. Imports only NumPy (and pandas for ``walking``), nothing
else of ``gaitlib``, so a robot controller can vendor ``controller.py``, ``personal.py``, ``estimator.py`` and
``relock.py`` as they are.
"""

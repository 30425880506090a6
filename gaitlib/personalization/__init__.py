"""Personalization (docs/study.md section 15): a new person from a few strides.

Takes in: any population model's curves at the T tasks (T, J, 150), the training subjects' own mean curves
at the same tasks (S, T, J, 150) and the new person's calibration strides at one task (k, J, 150), all in
degrees. Gives out: that person's curves at the T tasks (T, J, 150). Methods ``population``, ``offset``,
``deviation``, ``map`` and ``recommended`` (chosen on the training subjects only). The maths is NumPy-only
and lives in ``gaitlib.deploy.personal``, so that the controller (``Controller.personalized``) does the same
on a device without the rest of ``gaitlib``.
"""

from gaitlib.deploy.personal import (
    CHOICES,
    METHODS,
    PersonalMap,
    fit_map,
    personalize,
    personalize_and_choose,
    recommended_method,
)

__all__ = ["CHOICES", "METHODS", "PersonalMap", "fit_map", "personalize", "personalize_and_choose",
           "recommended_method"]

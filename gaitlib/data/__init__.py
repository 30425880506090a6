"""Data: the ``InclineExperiment.mat`` loader, the synthetic stand-in in the same layout, and preprocessing.

Takes in: a data file (or none: the synthetic stand-in). Gives out: ``GaitData`` (strides per subject, task and
joint), then ``Targets`` (the inter-subject mean and SE per task, phase and joint, ``data/targets.csv``) and the
normalised model inputs.
"""

from .loader import (
    N_PHASE,
    SYNTHETIC_ATTR,
    DataFileError,
    GaitData,
    load_incline_experiment,
    parse_trial_name,
    subject_names,
    trial_name,
)

__all__ = ["N_PHASE", "SYNTHETIC_ATTR", "DataFileError", "GaitData", "load_incline_experiment", "parse_trial_name",
           "subject_names", "trial_name"]

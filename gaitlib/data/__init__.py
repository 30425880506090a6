"""Data: the ``InclineExperiment.mat`` loader, its continuous walks (``continuous``), the LocoHub phase-indexed
reader and writer (``locohub``), the synthetic stand-in in the ``.mat`` layout (``synth``, its walks
``synth_walks``), and preprocessing.

Takes in: a data file, ``.mat`` or LocoHub ``.parquet`` (or a folder of them), or none: the synthetic stand-in.
Gives out: ``GaitData`` (strides per subject, task and joint), then ``Targets`` (the inter-subject mean and SE
per task, phase and joint, ``data/targets.csv``) and the normalised model inputs; and, from a ``.mat`` file's
``Continuous`` group, ``Walk``s (angles over time, heel strikes, and their phase, speed and incline as truth).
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


def load_gait(path, side: str = "right", joints: tuple[str, ...] = ("hip", "knee", "ankle")) -> GaitData:
    """Any supported data file: LocoHub phase-indexed parquet (a file or a folder of them) or the ``.mat``."""
    from .locohub import is_locohub, read_locohub

    return read_locohub(path, joints, side) if is_locohub(path) else load_incline_experiment(path, side, joints)


def load_study_gait(output_dir, study) -> GaitData:
    """The strides a study's targets came from: the file ``data/source.json`` names (the real one or the
    synthetic one), read with the study's side and joints. The one loader every stage after preprocessing uses."""
    from gaitlib.common.runs import read_source

    return load_gait(read_source(output_dir)["source"], side=study.side, joints=study.joints)


def data_subjects(path) -> list[str]:
    """The subjects of any supported data file."""
    from .locohub import is_locohub

    return load_gait(path).subjects if is_locohub(path) else subject_names(path)


__all__ = ["N_PHASE", "SYNTHETIC_ATTR", "DataFileError", "GaitData", "load_incline_experiment", "parse_trial_name",
           "subject_names", "trial_name", "load_gait", "load_study_gait", "data_subjects"]

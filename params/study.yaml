# The study's fixed facts (STUDY.md sections 1-4). One place for each.
seed: 42                      # default seed for synthetic data and training
side: right                   # leg whose angles are modelled
joints: [hip, knee, ankle]    # model outputs, in this order
n_phase: 150                  # samples per gait cycle
speeds: [0.8, 1.0, 1.2]       # m/s, the task grid's speed axis
inclines: [-10, -7.5, -5, -2.5, 0, 2.5, 5, 7.5, 10]   # deg, the incline axis
training_threads: 1           # TensorFlow intra- and inter-op threads of every training: fixed, so results never depend on --jobs
outlier_sd: 3.0               # a stride further than this many SD from the pooled mean at any instant is dropped

# Inputs normalised to [0, 1] (eq. 12): (value - low) / (high - low)
normalisation:
  incline: {low: -10.0, high: 10.0}   # deg
  speed: {low: 0.6, high: 1.4}        # m/s, the paper's range

models:
  hidden: [128, 512, 16]      # units of the three hidden layers
  names: [dnn, lstm, gru, bilstm, bigru, lstm_gru, bilstm_bigru]
  ensembles:                  # averaged, never trained themselves
    lstm_gru: [lstm, gru]
    bilstm_bigru: [bilstm, bigru]

losses: [proposed, mae, mse]

# Synthetic stand-in (STUDY.md section 1)
synthetic:
  n_subjects: 10
  strides: [15, 30]           # strides per subject and trial, inclusive range
  outlier_fraction: 0.02      # share of strides replaced by gross outliers
  stepsout_fraction: 0.04     # share of strides the "lab" marks as bad

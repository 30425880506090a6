# The study's fixed facts (docs/study.md sections 1-4). One place for each.
seed: 42                      # seed of the synthetic data and of personalization's stride draws (training: a profile's seeds)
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

# Personalization (docs/study.md 15): a new person from k strides at the calibration task, inside each LOSO fold
personalization:
  calibration_task: [1.0, 0.0]   # (speed m/s, incline deg): where the calibration strides are recorded
  strides: [1, 2, 5, all]        # k: strides drawn without replacement from the person's kept strides there
  draws: 5                       # R seeded draws per k ('all': one)

# Synthetic stand-in (docs/study.md section 1)
synthetic:
  n_subjects: 10
  strides: [15, 30]           # strides per subject and trial, inclusive range
  outlier_fraction: 0.02      # share of strides replaced by gross outliers
  stepsout_fraction: 0.04     # share of strides the "lab" marks as bad

# The training recipe `converge` (docs/study.md 16) of every training: main runs, the periodic ablation, LOSO
# folds, the search's trials and final fit. A profile's `recipe: paper` trains as the paper did instead
# (fixed epochs, no clipping, no schedule, the last epoch's weights). Chosen on training tasks only:
# docs/convergence.md.
recipe:
  clipnorm: 1.0        # gradients clipped by global norm (Keras' global_clipnorm)
  warmup_epochs: 10    # the rate ramps up linearly to the profile's learning_rate over the first epochs
  hold_epochs: 30      # no cut of the rate and no stop before this epoch (every seed first leaves a plateau at the mean)
  escape_fraction: 0.1 # nor while the loss is above 0.1 x its first epoch's: the seed is still on that plateau
  lr_factor: 0.5       # then the rate x lr_factor ...
  lr_patience: 5       # ... after lr_patience epochs without a relative improvement of min_delta in the training loss
  min_lr: 1.0e-5
  stop_patience: 10    # stop after stop_patience epochs without such an improvement; the profile's epochs is a cap
  min_delta: 1.0e-2    # relative: the training loss must fall below best x (1 - min_delta)
  # The recipe `budget` (a profile's `recipe: budget`; docs/convergence.md "The budget recipe"): every seed trains
  # exactly its model family's epochs (the profile's `epochs` is not read), Adam's rate a Keras schedule stepped per
  # batch: a linear warm-up from 0 to the profile's learning_rate, then a decay to floor x that rate at the end of
  # the last epoch; no plateau cut, no early stop; the last epoch's weights; a non-finite loss stops the seed.
  # Chosen on training tasks only (docs/convergence.md, "The budget recipe's choice"); no profile uses it yet.
  budget:
    clipnorm: 1.0        # gradients clipped by global norm (Keras' global_clipnorm)
    schedule: linear     # the decay after the warm-up: linear (PolynomialDecay, power 1) or cosine (CosineDecay)
    warmup_epochs: 5     # the linear warm-up, below every family's budget
    floor: 0.0           # the rate at the end of the last epoch, as a fraction of the peak
    epsilon: 1.0e-7      # Adam's epsilon (Keras' default)
    epochs:              # per model family; an ensemble (lstm_gru, bilstm_bigru) trains nothing: its members do
      dense: 120         # dnn
      recurrent: 120     # lstm, gru
      bidirectional: 120 # bilstm, bigru

# Online estimation (docs/estimation.md; study part `estimation`, notebook 08): an extended Kalman filter over
# [phase, phase rate, speed, incline] with any trained model's controller.npz as its measurement model
# (gaitlib.deploy.estimator). Read by the estimation part and by preprocessing (the stand-in's walks); no other
# job reads this file, so editing it reruns only those.
sample_rate_hz: 100               # the walks' samples, as the real file's Continuous recordings
measurement_sets:                 # what the filter measures: each joint's angle and its velocity
  hip: [hip]                      # a knee-ankle prosthesis measures the thigh
  all: [hip, knee, ankle]         # an exoskeleton can measure all three
imu:
  angle_noise_deg: 1.0            # white noise on every measured angle, as a thigh IMU's orientation gives it
  seed: 7                         # of that noise (the same for every model: paired comparisons)
velocity_filter:
  cutoff_hz: 8.0                  # the measured velocity: a causal low-pass of the angle's backward difference
  lag_modelled: true              # the measurement model reads the velocity at phase - rate x the differentiator's
                                  # lag (32.5 ms at 8 Hz), in R too; false: the lag left in R (docs/estimation.md)
phase_rate_hz: [0.4, 1.6]         # the state's phase rate is clipped to this range (strides per second)
process_noise:                    # Q = diag(q) x dt; rule (docs/estimation.md): a random-walk state crosses its
  phase: 1.0e-4                   # range in cross_s seconds at one SD, q = range^2 / cross_s; phase: timing jitter
  cross_s: {phase_rate_hz: 3000.0, speed_mps: 1000.0, incline_deg: 1000.0}   # (cycles^2 / s). Chosen on the LOSO
                                  # folds of AB02 and AB05 only (docs/estimation.md); 10 s each before
initial:                          # every walk starts here (speed, incline clipped to the model's trained range)
  state: [0.0, 1.0, 1.0, 0.0]     # phase, phase rate (1/s), speed (m/s), incline (deg)
  sd: [0.3, 0.3, 0.2, 5.0]
offsets: null                     # none; or {sd_deg: 5.0, limit_deg: 15.0, cross_s: 60.0}: an offset state per
                                  # measured angle, the person's angle minus the model's (deg), at 0 with SD sd_deg at
                                  # the start and after a kidnap, a random walk over +- sd_deg (q = (2 sd_deg)^2 /
                                  # cross_s), clipped to +- limit_deg. Measured, not adopted (docs/estimation.md)
relock:                           # gaitlib.deploy.relock: a filter whose last window_s of measurements a grid
  window_s: 1.0                   # state explains far better than its own is reset there (null: never)
  every_s: 0.25                   # each filter scored this often
  decimate: 4                     # every 4th sample of the window kept
  min_cost: 3.0                   # searched when its own mean squared residual / R is above this ...
  ratio: 0.5                      # ... reset when the grid's best costs under this x its own
  phases: 128                     # the grid: phases x rates over phase_rate_hz x inclines x speeds over the
  rates: 13                       # model's trained range
  inclines: 5
  speeds: 3
  sd: [0.02, 0.1, 0.2, 2.5]       # the covariance after a relock: SDs of phase, rate (1/s), speed (m/s), incline
divergence_trace: 1.0e+6          # a covariance whose trace exceeds this (or is not finite) resets to the initial one
kidnap:                           # the anchor's robustness test
  stride: 3                       # the state is reset in the walk's third stride ...
  at: [0.01, 0.75]                # ... at a uniform fraction of it
  phase_rate_hz: [0.0, 5.0]       # to phase U(0, 1), phase rate U(these), speed and incline U(trained range)
  recover_strides: [1, 3, 5]      # recovered within k strides: every later sample within the tolerances of the
  phase_tolerance: 0.025          # same filter's run without the reset (cycles)
  incline_tolerance_deg: 2.5
  seed: 11
walks:                            # the synthetic stand-in's Continuous group (gaitlib/data/synth_walks.py)
  constant: 4                     # walks per subject at constant speed and incline, at distinct grid tasks
  ramps: 2                        # walks per subject whose speed and incline ramp linearly between two grid tasks
  strides: 12                     # full strides per walk (heel strike to heel strike)
  stride_time_s:                  # the cadence follows speed: at_0_8_mps + per_mps x (speed - 0.8 m/s)
    at_0_8_mps: 1.25
    per_mps: -0.35
  subject_stride_time_sd: 0.04    # a subject's own cadence: its stride times x (1 + N(0, this)), drawn per subject
  stride_time_sd: 0.03            # stride-to-stride variation of the stride time, relative
  blend: 0.1                      # consecutive strides cross-fade over this fraction of a stride each side of a
                                  # heel strike, so that no angle jumps there
  margin: [0.2, 0.8]              # the recording starts U(this) of a stride before the first heel strike and
                                  # ends as much after the last
  seed: 5                         # the walks' own random stream: [the stand-in's seed, this]
profiles:                         # how much of it each profile runs
  smoke: {subjects: 1, walks: 1, kidnap_trials: 1, measurement_sets: [hip], samples: 420, seeds: 1}
  quick: {subjects: all, walks: all, kidnap_trials: 3, measurement_sets: [hip, all]}
  paper: {subjects: all, walks: all, kidnap_trials: 10, measurement_sets: [hip, all]}

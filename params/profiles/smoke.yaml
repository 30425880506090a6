# Seconds per model: for tests only. The errors mean nothing.
epochs: 2
learning_rate: 0.01
batch_size: 64
seeds: [1, 2]   # training seeds, paired across models, losses and cases (docs/study.md section 12)
shuffle: epoch          # epoch: a fresh seeded batch order every epoch (Keras 2, the paper); keras: Keras 3's one permutation
recipe: converge        # docs/study.md 16: clipping, schedule, stop at convergence (epochs: the cap), best weights; paper: fixed epochs
fast: true              # the fast training path (gaitlib.fastfit); false: Keras' plain model.fit
tune: false             # true: KerasTuner's Bayesian search picks epochs, learning rate, batch size first
validation_tasks: 2     # training tasks held back from fitting to score the search (never test tasks)
search_workers: 0       # > 0: the search in KerasTuner's distributed mode with that many tuner processes (docs/cluster.md)
search:
  max_trials: 2
  epochs: [1, 2]                  # [low, high], integers
  learning_rate: [0.001, 0.01]    # [low, high], sampled log-uniformly
  batch_size: [32, 64]            # choices
# Beyond the paper (docs/study.md 14, 13): the periodic phase-encoding ablation and leave-one-subject-out
periodic:
  seeds: [1, 2]
loso:
  seeds: [1]              # one seed per fold: the CI is over subjects

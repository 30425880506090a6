# The paper's settings: its Bayesian search found 500 epochs, learning rate 1e-2, batch size 10.
# With tune: true the search runs first (over the ranges below) and its best values are used.
epochs: 500
learning_rate: 0.01
batch_size: 10
seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]   # training seeds, paired across models, losses and cases (docs/study.md section 12)
shuffle: epoch          # epoch: a fresh seeded batch order every epoch (Keras 2, the paper); keras: Keras 3's one permutation
recipe: converge        # docs/study.md 16: clipping, schedule, stop at convergence (epochs: the cap), best weights; paper: fixed epochs
fast: true
tune: false
validation_tasks: 2
search_workers: 0       # > 0: the search in KerasTuner's distributed mode with that many tuner processes (docs/cluster.md)
search:
  max_trials: 10
  epochs: [100, 500]
  learning_rate: [0.0001, 0.01]
  batch_size: [10, 32, 64]
# Beyond the paper (docs/study.md 14, 13), in full: every seed, the profile's own training settings
periodic:
  seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
loso:
  seeds: [1]            # one seed per fold: the CI is over subjects

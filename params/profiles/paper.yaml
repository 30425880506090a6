# The paper's settings: its Bayesian search found 500 epochs, learning rate 1e-2, batch size 10.
# With tune: true the search runs first (over the ranges below) and its best values are used.
epochs: 500
learning_rate: 0.01
batch_size: 10
fast: true
tune: false
validation_tasks: 2
search:
  max_trials: 10
  epochs: [100, 500]
  learning_rate: [0.0001, 0.01]
  batch_size: [10, 32, 64]
